from rcbench.harness.cli import main

raise SystemExit(main())
