"""The run lifecycle, one for local and remote runs alike: a launcher and two nodes.

``plan`` (what each process is given from the checked configuration), ``pair`` (the
lifecycle: :class:`~hil.lifecycle.pair.ProcessPair` over node clients, ``launch``),
``session`` / ``node`` (the paired session and the node process, ``hil node``),
``process_main`` (each end's process). What a run folder holds and how a run ends
(:mod:`hil.rundir`, :mod:`hil.signals`) are shared with the analysis, one level up.
"""
