import sys

from mono_ssl.cli import main

sys.exit(main())
