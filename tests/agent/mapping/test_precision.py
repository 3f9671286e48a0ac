"""Float64 is scoped to the package's jax calls: importing it leaves JAX's global setting alone.

Each check runs in a fresh interpreter (JAX's configuration is per process). The same script
runs twice, concurrently: once as is, once with ``jax_enable_x64`` switched on globally before
the import. The results of the public functions (MAP fits with both backends, the log posterior,
a GP posterior, NUTS with both potentials) must be float64, the same in both, and match float64
values of the same data.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]

SCRIPT = r"""
import json
import sys
from concurrent.futures import ThreadPoolExecutor

import jax

if sys.argv[1] == "global":
    jax.config.update("jax_enable_x64", True)

import numpy as np

import agent.mapping.gp
import agent.mapping.hyper
import agent.mapping.kernel
import agent.mapping.nuts
import agent.mapping.objective
import agent.mapping.priors
import agent.mapping.scalable
import agent.mapping.sparse
from agent.mapping.gp import GPMap, Hyperparameters
from agent.mapping.hyper import fit_map_result, log_posterior
from agent.mapping.kernel import pad_points, padded_cholesky
from agent.mapping.nuts import fit_nuts

out = {"x64_after_import": bool(jax.config.jax_enable_x64)}
rng = np.random.default_rng(5)
x = rng.random((20, 2))
x[3] = x[4]  # a duplicate location: the Cholesky factor needs float64
y = np.sin(5.0 * x[:, 0]) + 0.1 * rng.standard_normal(20)
r = np.linspace(1.0, 4.0, 20)
h = Hyperparameters(0.6, 0.09, 0.04)
for backend in ("numpy", "jax"):
    for name, scale in (("", None), ("_r", r)):
        fit = fit_map_result(x, y, backend=backend, noise_scale=scale)
        out[f"map_{backend}{name}"] = [*fit.hyper.log_array(), fit.log_density]
out["log_posterior"] = [log_posterior(x, y, h), log_posterior(x, y, h, noise_scale=r)]
with ThreadPoolExecutor(1) as pool:  # another thread: the float64 context is per thread
    out["log_posterior_thread"] = [pool.submit(log_posterior, x, y, h).result()]
xp, _, mask = pad_points(x, y, 24)
chol = padded_cholesky(xp, mask, h.signal_var, h.lengthscale, h.noise_var + 1e-6)
out["dtypes"] = [str(chol.dtype)]
grid = np.stack(np.meshgrid(np.linspace(0, 1, 8), np.linspace(0, 1, 8)), -1).reshape(-1, 2)
gp = GPMap.create(grid, h).add(x[:10], y[:10]).add(x[10:], y[10:], noise_scale=r[10:])
out["gp"] = [*gp.grid_mean, *gp.grid_var, gp.log_marginal_likelihood]
settings = dict(num_warmup=10, num_samples=10, warm_warmup=2, max_tree_depth=3)
cold = fit_nuts(x, y, seed=2, **settings)
warm = fit_nuts(x, y, warm=cold.warm_state, potential="jax", noise_scale=r, **settings)
out["dtypes"] += [str(cold.diagnostics.samples.dtype), str(warm.diagnostics.samples.dtype)]
out["nuts"] = [*cold.diagnostics.samples.ravel(), *warm.diagnostics.samples.ravel()]
out["x64_after_calls"] = bool(jax.config.jax_enable_x64)
out["default_float"] = str(jax.numpy.asarray(1.0).dtype)
print(json.dumps(out))
"""


# float64 values of the script's data, computed with JAX in float64 throughout
EXPECTED = {
    "map_numpy": [-0.6204146791269425, -2.893259967322648, -3.0681267445568943, -18.545098673311752],
    "map_numpy_r": [-0.6459765383983077, -2.9129116981685725, -3.1077331950898555, -19.181692043582657],
    "log_posterior": [-15.151071031062894, -16.031567986115007],
}


def _run_both() -> tuple[dict[str, Any], dict[str, Any]]:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", SCRIPT, mode],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for mode in ("scoped", "global")
    ]
    results = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr[-3000:]
        results.append(json.loads(stdout.strip().splitlines()[-1]))
    return results[0], results[1]


@pytest.mark.slow
def test_import_leaves_x64_off_and_results_match_global_x64() -> None:
    scoped, global_x64 = _run_both()
    assert scoped["x64_after_import"] is False
    assert scoped["x64_after_calls"] is False
    assert scoped["default_float"] == "float32"  # the process's default is untouched
    assert global_x64["x64_after_import"] is True  # the reference run had it on throughout
    for run in (scoped, global_x64):
        assert run["dtypes"] == ["float64"] * 3
    assert scoped["log_posterior_thread"] == scoped["log_posterior"][:1]
    assert scoped.keys() == global_x64.keys()
    for key in scoped:
        if key.startswith(("map_", "log_posterior", "gp", "nuts")):
            np.testing.assert_allclose(scoped[key], global_x64[key], rtol=1e-12, atol=0.0, err_msg=key)
    for key, expected in EXPECTED.items():
        np.testing.assert_allclose(scoped[key], expected, rtol=1e-9, atol=0.0, err_msg=key)
