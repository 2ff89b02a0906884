"""Every kernel module compiles for CUDA (sm_90, PTX through NVRTC), also on a machine with no GPU.

CI has no GPU, so without this a kernel change that only the CUDA code generator rejects would go
unnoticed until the next session with a GPU. Warp's Linux and Windows wheels ship NVRTC; the test
is skipped only where this Warp build has no NVRTC for sm_90 (it then cannot compile for CUDA).
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
import warp as wp

from vdswarp import _warp

MODULES = ["apollonius", "granular", "packing", "collide", "sph", "render", "integrate"]


def _nvrtc_archs() -> set:
    _warp.init()
    runtime = getattr(getattr(wp, "_src", None), "context", None)
    runtime = getattr(runtime, "runtime", None)
    return set(getattr(runtime, "nvrtc_supported_archs", ()) or ())


@pytest.mark.parametrize("name", MODULES)
def test_kernel_module_compiles_for_cuda(name, tmp_path):
    if 90 not in _nvrtc_archs():
        pytest.skip("this Warp build has no NVRTC for sm_90")
    module = importlib.import_module(f"vdswarp.kernels.{name}")
    # into Warp's kernel cache (the folder of the module's hash, beside its CPU binary), where a
    # rerun of unchanged kernels finds the PTX and skips NVRTC (apollonius: ~60 s on 2 cores);
    # Warp versions that return no artifact paths compile into tmp_path instead
    paths = wp.compile_aot_module(module, arch=90, use_ptx=True)
    ptx = [Path(p) for p in paths or () if str(p).endswith(".ptx")]
    if not paths:
        wp.compile_aot_module(module, arch=90, module_dir=str(tmp_path), use_ptx=True)
        ptx = list(tmp_path.glob("*.sm90.ptx"))
    assert len(ptx) == 1 and ptx[0].is_file(), ptx
    text = ptx[0].read_text()
    kernels = [k.key for k in module.__dict__.values() if isinstance(k, wp.Kernel)]
    assert kernels, f"no kernels found in vdswarp.kernels.{name}"
    for key in kernels:
        assert key in text, f"kernel {key} missing from the PTX of vdswarp.kernels.{name}"
