"""The warm start (issue 23): what a run without figures does not import, and where that is decided."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# ffsm's command line in this interpreter, reporting which heavy modules the run imported
_RUN = r"""
import json, sys
from ffsm.cli import main
try:
    main()
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "matplotlib": "matplotlib" in sys.modules, "dask_array": "dask.array" in sys.modules,
                  "distributed": "distributed" in sys.modules}))
"""


def _run(*args):
    out = subprocess.run([sys.executable, "-c", _RUN, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1]), out


def test_a_run_without_figures_imports_neither_matplotlib_nor_dask_arrays(tmp_path):
    got, out = _run("run", "scenarios/p2_nominal.toml", "-c", "PPASTDO", "--horizon", "0.2", "--no-figures",
                    "-o", str(tmp_path / "r"))
    assert got["code"] == 0, out.stderr
    assert (tmp_path / "r" / "result.nc").is_file()
    assert not got["matplotlib"] and not got["dask_array"]
    assert not got["distributed"]  # xarray's writer did not import it (ffsm.cli._no_dask_scheduler)
    import xarray as xr

    with xr.open_dataset(tmp_path / "r" / "result.nc") as ds:
        assert ds.sizes["time"] > 10 and bool(ds["tool_position"].notnull().all())
    got, out = _run("run", "scenarios/p2_nominal.toml", "-c", "PPASTDO", "--horizon", "0.2", "-o", str(tmp_path / "f"))
    assert got["code"] == 0 and got["matplotlib"], out.stderr
    assert list((tmp_path / "f").glob("*.png"))


def test_ffsm_as_a_library_leaves_xarray_to_recognise_dask_arrays():
    """Only the command line tells xarray that no dask array will appear; a user's process keeps dask arrays."""
    code = ("import ffsm, ffsm.study, ffsm.results, dask.array as da, xarray as xr\n"
            "v = xr.DataArray(da.zeros((4, 3), chunks=2), dims=('a', 'b'))\n"
            "from xarray.backends import locks, writers\n"
            "print(v.chunks is not None, locks.get_dask_scheduler.__module__, writers.get_dask_scheduler.__module__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    # the scheduler question too is xarray's own outside the command line (ffsm.cli._no_dask_scheduler)
    assert out.stdout.split() == ["True", "xarray.backends.locks", "xarray.backends.locks"], out.stderr


def test_the_figures_are_there_when_asked_for():
    from ffsm import results

    assert callable(results.plot_errors) and callable(results.save_run_figures)
    assert set(results.__all__) >= results._FIGURES
