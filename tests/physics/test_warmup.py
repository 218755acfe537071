"""``swabsim warmup`` (physics/warmup.py): every engine path compiled into numba's cache."""


def test_warmup_command_compiles_every_engine_path():
    """``swabsim warmup`` (run by scripts/test.sh and swabsim serve) exits 0; afterwards a first
    simulation in a fresh process finds the kernels in numba's cache."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "swabsim", "warmup"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0 and "engine kernels ready" in out.stdout, out.stderr
    code = (
        "import numpy as np; from swabsim.physics import simulate; from swabsim.physics.verify import "
        "_bent_tube_case; from swabsim.physics import _kernels as K; f, t, _ = _bent_tube_case(); "
        "simulate(np.zeros(3), [0.07, 0, 0.01], 0.1, field=f, target=t, time_limit=0.02); "
        "st = K.run_steps.stats; print(sum(st.cache_hits.values()), sum(st.cache_misses.values()))"
    )
    hits, misses = map(
        int,
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True
        ).stdout.split()[-2:],
    )
    assert hits >= 1 and misses == 0, (hits, misses)  # loaded from the cache, not compiled
