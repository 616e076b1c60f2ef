"""Importing the package compiles nothing; a second process reuses Numba's on-disk cache."""
import json
import os
import subprocess
import sys
import textwrap

_LIST_DISPATCHERS = textwrap.dedent("""
    import importlib, json, pkgutil, sys
    import numba.core.registry
    import openvins_py
    mods = [m.name for m in pkgutil.walk_packages(openvins_py.__path__, 'openvins_py.')
            if '.cli' not in m.name and '.experiments' not in m.name]
    compiled, count = [], 0
    for name in mods:
        mod = importlib.import_module(name)
        for attr, obj in vars(mod).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.__module__ == name:
                count += 1
                if obj.signatures:
                    compiled.append(name + '.' + attr)
    print(json.dumps({'count': count, 'compiled': compiled}))
""")


def _run(code, env):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_compiles_no_kernel(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    res = _run(_LIST_DISPATCHERS, env)
    assert res["count"] > 20, "expected the package's Numba kernels to be found"
    assert res["compiled"] == []


def test_second_process_loads_kernels_from_cache(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    code = textwrap.dedent("""
        import json, numpy as np
        from openvins_py.utils import quat_ops as qo
        from openvins_py.cam import kernels as ck
        qo.exp_so3(np.array([0.1, 0.2, 0.3]))
        ck.radtan_distort(np.zeros((3, 2)), np.array([400., 400, 300, 200, 0.1, 0.01, 0, 0]))
        stats = [qo.exp_so3.stats, ck.radtan_distort.stats]
        print(json.dumps({'hits': sum(sum(s.cache_hits.values()) for s in stats),
                          'misses': sum(sum(s.cache_misses.values()) for s in stats)}))
    """)
    first = _run(code, env)
    second = _run(code, env)
    assert first["misses"] >= 2 and first["hits"] == 0
    assert second["hits"] >= 2 and second["misses"] == 0
