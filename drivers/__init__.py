"""The rig's CAN protocol: DBC, codecs, end-to-end protection, calibration, drive adapters.

``pendulum_rig.dbc`` is the source of truth; ``README.md`` beside this file has the
message table and a map of the modules. Nothing here knows about controllers or physics.
"""
