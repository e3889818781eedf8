from favor.cli import main

raise SystemExit(main())
