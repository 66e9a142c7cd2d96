import sys

from endolock.cli import main

sys.exit(main())
