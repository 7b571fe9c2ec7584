"""``python -m rig.emulator``: the same as ``gimbal-rig emulate``."""

from rig.emulator.process import main

raise SystemExit(main())
