"""``python -m torchnav.cli``."""

import sys

from torchnav.cli.app import main

sys.exit(main())
