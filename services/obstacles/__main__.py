import sys

from services.obstacles.node import main

sys.exit(main())
