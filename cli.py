"""Run the bc2rl command line from a checkout: ``python cli.py --help``."""

from bc2rl.cli import main

if __name__ == "__main__":
    main()
