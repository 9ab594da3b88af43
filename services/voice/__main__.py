import sys

from services.voice.node import main

sys.exit(main())
