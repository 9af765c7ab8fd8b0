"""The rig's CAN protocol: DBC, codecs, end-to-end protection, calibration, drive adapters."""
