from rcbench.harness.commands.cli import main

raise SystemExit(main())
