"""The test suite mirrors the packages: ``tests/controller``, ``tests/drivers``,
``tests/virtual_rig``, ``tests/hil``; the tests here check the project as a whole.

Markers (registered in ``pyproject.toml``):

* ``slow``: a test that takes seconds (whole runs, reports, subprocesses).
  ``python -m pytest -q`` runs everything; ``-m "not slow"`` is the quick suite.
* ``realtime``: a test whose verdict depends on wall-clock time (a real-time loop, a
  thread or another process answering in time, signals). Each judges only what a loaded
  machine can promise (two CPU hogs beside it: ``../shared/tools/under-load``).
* ``socketcan``: needs SocketCAN and ``vcan0`` (see ``socketcan_env.py``).

This file's folder is on ``sys.path`` (pytest puts a root conftest's folder there), so
helper modules such as ``socketcan_env`` import by their name from any test folder.
"""
