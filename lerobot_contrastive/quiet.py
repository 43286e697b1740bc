"""A console-script start without third-party noise a user would have to learn to ignore.

- pygame (imported by gym-pusht) locates its data files through setuptools' deprecated `pkg_resources`, which
  warns on import (setuptools >= 67.5); the warning concerns pygame's internals only, so it is ignored for that
  one module. The package's __init__ imports this module, so it runs before anything imports pygame.
- LeRobot picks a dataset's video decoder on every `LeRobotDataset(...)` by importing torchcodec, and prints
  torchcodec's ~40-line loading report where FFmpeg's shared libraries are missing. The datasets this package
  writes and reads hold no video (frames are PNG images), so it names LeRobot's pyav backend instead
  (`VIDEO_BACKEND`), which is never asked to decode. scripts/setup.sh installs the libraries for lerobot-train.
"""

import warnings

VIDEO_BACKEND = "pyav"

warnings.filterwarnings("ignore", "pkg_resources is deprecated as an API", UserWarning, "pygame.pkgdata")
