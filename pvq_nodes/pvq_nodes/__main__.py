import sys

from pvq_nodes.cli import main

sys.exit(main())
