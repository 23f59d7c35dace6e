"""The reproduction of Shen & Jin (2024), Section 4: content beside the paper's scripts.

``telerecon report [--out docs]`` (``make report``) runs every experiment under
both gravity settings (``sim.gravity`` 9.81 and 0) and both readings of the
SMDO's etahat equation, and writes REPRODUCTION.md (each claim, our number, a
verdict, the naive baselines beside the paper's methods), the paper's figures
and ``reproduction.json`` (every number quoted, with the overrides that made it).

* :mod:`.plan`: what runs, the paper's values, each claim's words and thresholds;
* :mod:`.results`: the typed results (one dataclass per method, run, setting, row)
  and the measurements that make them from a run;
* :mod:`.experiments`: running the plan, the gain searches, :func:`~.experiments.compute`;
* :mod:`.rules`: the claims' rules (numbers in, verdict out) and the claims;
* :mod:`.figures`: the figures; :mod:`.text`: the markdown;
* :mod:`.report`: :func:`~.report.generate`, the files written only when changed.

Importing this package imports none of them (the CLI imports ``.report`` when
``telerecon report`` runs).
"""
