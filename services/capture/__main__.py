import sys

from services.capture.node import main

sys.exit(main())
