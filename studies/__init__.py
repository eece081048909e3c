"""The paper's experiments, run on the digital twin and reported beside the paper's numbers
(``flinglab study NAME``).

Layer: above ``robot``, ``vision`` and ``sessions`` (a study drives the twin and keeps its runs as
ordinary sessions), below ``console`` (whose CLI starts it); it imports no UI.

- :mod:`studies.spec` — a run (:class:`~studies.spec.RunSpec`) and the presets' sizes;
- :mod:`studies.protocol` — the paper's protocols as session configurations;
- :mod:`studies.twin` — the twin a run executes on; :mod:`studies.worker` — one run, anywhere;
- :mod:`studies.dispatch` — in this process, a local process pool, or a Ray cluster;
- :mod:`studies.driver` — plan, skip what is done, run, import, analyse, report;
- :mod:`studies.stats`, :mod:`studies.report`, :mod:`studies.paper` — statistics, the report files,
  the paper's numbers;
- one module per study: :mod:`~studies.methods`, :mod:`~studies.params`, :mod:`~studies.grasp`,
  :mod:`~studies.priors`, :mod:`~studies.stopping`.
"""
