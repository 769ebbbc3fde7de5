"""The reference the generated firmware core computes, for tuning against the core's arithmetic.

The generated core has its gains compiled in, so evaluating candidates *on* it would mean
generating and compiling a core per candidate (``benchmarks/bench_tune.py --sil`` measures
that). Instead the controller is given the reference the core computes itself (float32, from
its tick count): :func:`firmware_references` records it once from the core's host build (it
does not depend on the gains), and :class:`GivenReference` hands a recorded reference to a
reference controller in place of the simulator's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.spec import Spec
from .search import TuneError


class GivenReference:
    """A reference controller that is given a recorded reference instead of the sim's."""

    float32 = True

    def __init__(self, controller, reference: np.ndarray):
        self._c = controller
        self._ref = reference
        self._k = 0

    def reset(self) -> None:
        self._c.reset()
        self._k = 0

    def step(self, meas, ref=None):
        r = self._ref[self._k]
        self._k += 1
        return self._c.step(meas, (tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9])))


def firmware_references(spec: Spec, kind: str, trajectories: Sequence[str],
                        samples: Sequence[int]) -> list[np.ndarray]:
    """The reference the generated control core computes at samples ``0 .. n-1`` of each trajectory.

    For each trajectory the firmware project of ``spec`` is generated into a temporary
    directory (:func:`arssmc_codegen.generate.generate`), its core built for the host and
    stepped ``n`` times (:class:`arssmc.sil.SilController`, fed the exact reference pose so
    nothing saturates); each row is the core's ``ref_pos, ref_vel, ref_acc`` (float32 values).
    The reference depends on the tick count only, not on the gains, so it is recorded once.
    """
    import tempfile

    from ..core.trajectory import load_trajectory

    try:
        from arssmc_codegen.generate import generate

        from ..sil import SilBuildError, SilController
    except ImportError as exc:  # pragma: no cover - both are part of the project
        raise TuneError("--reference", f"the firmware reference needs the code generator and "
                                       f"arssmc.sil ({exc}); use --reference model") from None
    rate = spec.controller.rate_hz
    out = []
    for t, n in zip(trajectories, samples):
        traj = load_trajectory(t)
        with tempfile.TemporaryDirectory(prefix="arssmc-tune-ref-") as tmp:
            generate(spec, Path(tmp) / "project", controller_kind=kind, trajectory=t)
            try:
                ctl = SilController(Path(tmp) / "project", build_dir=Path(tmp) / "build")
            except SilBuildError as exc:
                first = str(exc).splitlines()[0]
                raise TuneError("--reference", f"building the firmware core for the host failed "
                                               f"({first}); use --reference model") from None
            ctl.reset()
            arr = np.empty((n, 9))
            for k in range(n):
                pos, vel, _acc = traj.reference(k / rate)
                ctl.step((pos, vel, 0.0))
                rp, rv, ra = ctl.reference()
                arr[k, 0:3], arr[k, 3:6], arr[k, 6:9] = rp, rv, ra
        out.append(arr)
    return out
