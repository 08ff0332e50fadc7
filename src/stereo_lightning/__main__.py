"""``python -m stereo_lightning`` entry point (the process settings of :mod:`stereo_lightning.entry`, then the CLI)."""

from stereo_lightning.entry import main

if __name__ == "__main__":
    main()
