from alice.cli import main

raise SystemExit(main())
