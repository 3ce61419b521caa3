from hil.cli.main import main

raise SystemExit(main())
