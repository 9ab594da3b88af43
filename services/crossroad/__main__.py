import sys

from services.crossroad.node import main

sys.exit(main())
