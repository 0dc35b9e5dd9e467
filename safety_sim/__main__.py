from safety_sim.cli import main

raise SystemExit(main())
