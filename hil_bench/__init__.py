"""The bench: what composes the whole system, above the nodes.

The top floor of the project: the only package that imports both ``tcu`` and
``ecu_emulators`` (which never import each other, nor this). It holds the in-process
lockstep launch (:class:`hil_bench.launch.LaunchRun`, the ``hil-launch`` command), the
Rerun blueprint of the paper's figures, the fault report and campaigns (:mod:`hil_bench.sweep`,
the ``hil-sweep`` command).
"""
