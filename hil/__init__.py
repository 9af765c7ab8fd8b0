"""The HIL bridge: configuration, the fixed-rate loop, safety, logging and the ``hil`` CLI."""
