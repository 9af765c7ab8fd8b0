"""The emulated rig as a CAN bus peer (physics written independently of ``controller``)."""
