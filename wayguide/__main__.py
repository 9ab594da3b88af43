import sys

from wayguide.cli import main

sys.exit(main())
