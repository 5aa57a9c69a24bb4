"""Load gsplat 1.5.3's pure-torch reference stages as an optional CPU oracle (spec §13.2).

gsplat's public ops JIT-compile a CUDA extension on first use when a CUDA compiler is present. A stub
``gsplat.cuda._backend`` module with ``_C = None`` is placed in ``sys.modules`` before the import, so
any accidental CUDA call fails at once (AttributeError) instead of building; the extension cache is
pointed at a temporary directory as a second guard. Only ``gsplat.cuda._torch_impl`` is used.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import tempfile
import types


def load_gsplat_torch_impl():
    """Return ``gsplat.cuda._torch_impl`` (gsplat 1.5.3) or None when gsplat is not installed."""
    if importlib.util.find_spec("gsplat") is None:
        return None
    os.environ.setdefault("TORCH_EXTENSIONS_DIR", tempfile.mkdtemp(prefix="dyn3d-gsplat-ext-"))
    if "gsplat.cuda._backend" not in sys.modules:
        stub = types.ModuleType("gsplat.cuda._backend")
        stub._C = None
        sys.modules["gsplat.cuda._backend"] = stub
    try:
        import gsplat
        from gsplat.cuda import _torch_impl
    except Exception:  # a broken optional install must not break the suite
        return None
    if getattr(gsplat, "__version__", None) != "1.5.3":
        return None
    return _torch_impl
