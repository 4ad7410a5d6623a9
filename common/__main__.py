import sys

from wavedrive.common.cli import main

sys.exit(main())
