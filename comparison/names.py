"""Names the CLI offers before anything heavy is imported."""

#: Closed-loop controllers by name (:func:`comparison.controllers.make_controller`).
#: ``realtime-qpoases`` is the realtime QP with CasADi's qpOASES instead of OSQP: an active-set
#: solver, for the QPs where OSQP's ADMM does not converge (e.g. the EV at its slip limit).
#: ``realtime-osqp-only`` is the realtime controller with OSQP alone: no exact shortcuts (unconstrained
#: optimum, dual and previous active set) and no qpOASES rescue, as the paper solved it.
CONTROLLERS = ("realtime", "realtime-trajectory", "realtime-qpoases", "realtime-osqp-only", "cftoc", "nmpc")

#: Plant kinds by name (:func:`comparison.plants.make_plant`); a user's plant is ``module:attr``.
#: ``latstab-python`` is latstab's plant integrated in Python floats: the oracle of its compiled engine.
PLANTS = ("latstab", "latstab-python", "commonroad-mb", "commonroad-std", "commonroad-st")

#: How a sweep's LocalCluster workers start (:func:`comparison.sweep.run_sweep`): ``fork`` is the
#: default on Linux, ``spawn`` elsewhere.
START_METHODS = ("fork", "spawn", "forkserver")
