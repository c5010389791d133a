import sys

from crane_hil.cli import main

sys.exit(main())
