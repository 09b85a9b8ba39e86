"""The compiled kernels a comparison calls: compiled (or loaded from numba's cache) ahead of the run, and
whether numba's cache already holds them (the CLI announces a first run's compile)."""

from __future__ import annotations

import time

from services.distance.engine import warm_up
from services.distance.intersections import warm_up as warm_up_intersections
from services.presets import Preset


def _warm_up(preset: Preset) -> float:
    """Compile (or load from numba's cache) every kernel the run calls; returns the seconds it took."""
    clock = time.perf_counter()
    warm_up_kernels(signed=preset.distance.signed, pictures="png" in preset.export.formats)
    return time.perf_counter() - clock


def warm_up_kernels(*, signed: bool = True, pictures: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels a run calls: distances, sampling, the best fit's,
    certified bounds, and with ``signed`` the self-intersection check of a signed run's target, with ``pictures``
    the preview's rasteriser. A worker calls it with every part before it forks its pool children."""
    from services.alignment.kernels import warm_up as warm_up_alignment
    from services.certify import warm_up as warm_up_certify
    from services.surface.check_kernels import warm_up as warm_up_checks
    from services.surface.repair_kernels import warm_up as warm_up_repair
    from services.surface.sampling import warm_up as warm_up_sampling

    warm_up_repair()
    warm_up_checks()
    warm_up()
    warm_up_alignment()
    warm_up_sampling()
    warm_up_certify()
    if signed:
        warm_up_intersections()
    if pictures:
        from services.picture.raster import warm_up as warm_up_raster

        warm_up_raster()


def kernels_compiled() -> bool | None:
    """Whether numba's cache holds the kernels of loading and the distance engine (None: numba's cache
    cannot be read).

    Looks at the index files numba reads before it compiles; an index is stale after its source file
    changes (an edit, an upgrade). A module counts as compiled when any of its cached kernels has an entry:
    kernels only ever called from other kernels (or only for point clouds) never get one of their own.
    This reads numba internals, hence the guard.
    """
    try:
        from numba.core.caching import FunctionCache
        from numba.core.registry import CPUDispatcher

        from services.distance import bvh, morton, pseudonormals, triangle
        from services.surface import check_kernels, repair_kernels, sampling

        for module in (repair_kernels, check_kernels, bvh, morton, pseudonormals, sampling, triangle):
            kernels = [kernel for kernel in vars(module).values() if isinstance(kernel, CPUDispatcher)]
            caches = [cache for cache in (getattr(kernel, "_cache", None) for kernel in kernels)
                      if isinstance(cache, FunctionCache)]
            if caches and not any(cache._cache_file._load_index() for cache in caches):
                return False
        return True
    except Exception:  # noqa: BLE001 - an unknown numba: say nothing rather than something wrong
        return None
