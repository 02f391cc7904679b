"""The run lifecycle, one for local and remote runs alike: a launcher and two nodes.

``pair`` (the lifecycle: :class:`~hil.lifecycle.pair.ProcessPair` over node clients, ``launch``),
``session`` / ``node`` (the paired session and the node process, ``hil node``), ``process_main``
(each end's process), ``runtime`` (both loops in one process), ``rundir`` / ``signals`` (what a
run folder holds and every way a run ends).
"""
