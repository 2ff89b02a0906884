"""Every kernel module compiles for CUDA (sm_90, PTX through NVRTC), also on a machine with no GPU.

CI has no GPU, so without this a kernel change that only the CUDA code generator rejects would go
unnoticed until the next session with a GPU. Warp's Linux and Windows wheels ship NVRTC; the test
is skipped only where this Warp build has no NVRTC for sm_90 (it then cannot compile for CUDA).
"""

from __future__ import annotations

import importlib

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
    wp.compile_aot_module(module, arch=90, module_dir=str(tmp_path), use_ptx=True)
    ptx = list(tmp_path.glob("*.sm90.ptx"))
    assert len(ptx) == 1, sorted(p.name for p in tmp_path.iterdir())
    text = ptx[0].read_text()
    kernels = [k.key for k in module.__dict__.values() if isinstance(k, wp.Kernel)]
    assert kernels, f"no kernels found in vdswarp.kernels.{name}"
    for key in kernels:
        assert key in text, f"kernel {key} missing from the PTX of vdswarp.kernels.{name}"
