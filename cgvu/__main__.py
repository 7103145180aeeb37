from cgvu.cli import main

raise SystemExit(main())
