from mislab.cli import main

raise SystemExit(main())
