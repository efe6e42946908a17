import sys

from server.stage_process.main import main

sys.exit(main())
