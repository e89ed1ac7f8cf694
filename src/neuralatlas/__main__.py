import sys

from neuralatlas.cli.main import main

sys.exit(main())
