import sys

from sgn.cli import main

sys.exit(main())
