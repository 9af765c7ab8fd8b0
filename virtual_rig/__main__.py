"""``python -m virtual_rig``: the rig as its own process (see ``virtual_rig.runner``)."""

import sys

from virtual_rig.runner import main

sys.exit(main())
