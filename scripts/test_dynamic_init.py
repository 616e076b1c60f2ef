#!/usr/bin/env python
"""Deprecated name of ``scripts/eval_dynamic_init.py`` (kept for one release)."""
import runpy
import sys
from pathlib import Path

if __name__ == "__main__":
    print("scripts/test_dynamic_init.py is deprecated: use scripts/eval_dynamic_init.py "
          "(same options)", file=sys.stderr)
    runpy.run_path(str(Path(__file__).with_name("eval_dynamic_init.py")), run_name="__main__")
