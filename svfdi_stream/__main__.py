import sys

from svfdi_stream.cli import main

sys.exit(main())
