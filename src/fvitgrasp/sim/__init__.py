"""Simulated bin picking in Drake (pydrake imported lazily, never torch).

- :mod:`~fvitgrasp.sim.models` — ``package://drake_models`` resolution, the
  ``FVITGRASP_DRAKE_MODELS`` local-folder override, the YCB object catalogue.
- :mod:`~fvitgrasp.sim.scenario` — the typed scenario dataclass <-> YAML.
- :mod:`~fvitgrasp.sim.station` — scene (plant, bins, object, cameras) and station
  (plus controllers) builders, the seeded drop.
- :mod:`~fvitgrasp.sim.perception` — render RGB-D, cloud of a bin's interior.
- :mod:`~fvitgrasp.sim.grasping` — antipodal search + Drake clearance checks + ranking.
- :mod:`~fvitgrasp.sim.planner` — keyframe IK, joint trajectory, WSG schedule.
- :mod:`~fvitgrasp.sim.episode` — one episode -> :class:`EpisodeResult`; trial summaries.

See ``docs/simulation.md``.
"""
