"""Shared command-line pieces: ``--set key=value`` overrides, logging, JSON output."""
import json
import logging
import math

import yaml


def add_common_args(ap):
    ap.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    help="override a config key (YAML value), e.g. --set use_fej=false; repeatable")
    ap.add_argument("--json", metavar="FILE", help="also write the summary numbers as JSON")
    ap.add_argument("--verbose", "-v", action="store_true", help="log at DEBUG level")
    ap.add_argument("--quiet", "-q", action="store_true",
                    help="no progress on stderr (frames, frames/s, ETA, initialization status)")


def parse_overrides(items):
    """``["max_slam=0", "use_fej=false"]`` -> ``{"max_slam": 0, "use_fej": False}``."""
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value) if value.strip() else ""
    return out


def setup_logging(verbose=False):
    from ..utils.threads import limit_blas_threads
    limit_blas_threads()
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")


def write_json(path, data):
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    with open(path, "w") as f:
        json.dump(clean(data), f, indent=2, sort_keys=True)
