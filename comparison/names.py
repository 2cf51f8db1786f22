"""Names the CLI offers before anything heavy is imported."""

#: Closed-loop controllers by name (:func:`comparison.controllers.make_controller`).
#: ``realtime-qpoases`` is the realtime QP with CasADi's qpOASES instead of OSQP: an active-set
#: solver, for the QPs where OSQP's ADMM does not converge (e.g. the EV at its slip limit).
CONTROLLERS = ("realtime", "realtime-trajectory", "realtime-qpoases", "cftoc", "nmpc")
