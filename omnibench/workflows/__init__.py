"""omnibench.workflows: commands that combine stages — :mod:`.demo` (render, train, evaluate,
report) and :mod:`.inference` (depth from a real calibrated rig). This layer sits above generation
(:mod:`omnibench.generate`), training (:mod:`omnibench.train`) and evaluation (:mod:`omnibench.eval`);
only the CLI (``omnibench demo``, ``omnibench infer``) imports it.
"""
