import sys

from services.odometry.node import main

sys.exit(main())
