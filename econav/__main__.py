from econav.cli import main

raise SystemExit(main())
