"""Gain tuning by a generalised pattern search (paper Sect. 6) at the target control rate.

Layers, usable apart; the modules, bottom up (each imports only those above it in this list):

- :mod:`~arssmc.tune.search` -- our own generalised pattern search over a box
  (:func:`~arssmc.tune.search.pattern_search`: log- or linearly scaled parameters, an
  opportunistic coordinate poll, expand x2 / contract x0.5), its outcomes (feasible points
  before infeasible ones) and a resumable checkpoint (JSON lines); it knows nothing of gains.
- :mod:`~arssmc.tune.reference` -- the reference the generated firmware core computes itself
  (float32, from its tick count), recorded once from the core's host build, so candidates can
  be evaluated against the core's own arithmetic without compiling a core per candidate.
- :mod:`~arssmc.tune.problem` -- the tuning problem of a spec
  (:class:`~arssmc.tune.problem.TuneProblem`): per-axis gains over scenarios (trajectories x
  disturbances x plants: the nominal robot plus optional Monte-Carlo parameter errors x output
  delays), the cost (mean weighted IAE, energy, total variation, saturation), feasibility (no
  divergence, the sampled-data condition ``mu_j < 2 delta_j / (kd_j h) / margin`` on every
  axis, optional stress cases, headroom of mu hat under its cap and a bound on how much the
  IAE grows with the output delay).
- :mod:`~arssmc.tune.objective` -- a point's outcome in this process, on the compiled closed
  loop (:mod:`arssmc.tune_eval`, ARSSMC) or the reference model (:mod:`arssmc.core.sim`,
  float32, any controller), with pruning against the incumbent's cost.
- :mod:`~arssmc.tune.evaluators` -- batches of points over local processes or the Dask engine
  of ``arssmc robustness``.
- :mod:`~arssmc.tune.spec_edit` -- the tuned spec: the input spec's text with the tuned gain
  values (and the target rate) replaced in place, comments kept, and a header comment
  recording the command, the objective and the final cost (no dates).
- :mod:`~arssmc.tune.confirm` -- the written spec rerun on the reference model or the SIL core.
- :mod:`~arssmc.tune.cli` -- ``arssmc tune`` (:func:`~arssmc.tune.cli.run_cli`).
"""
