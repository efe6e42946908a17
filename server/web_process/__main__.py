import logging
import sys

from server.web_process.main import main

logging.basicConfig(level=logging.INFO)
sys.exit(main())
