"""Thin shim: `python cli.py ...` is `tactool ...`."""

from tactool.cli import main

if __name__ == "__main__":
    main()
