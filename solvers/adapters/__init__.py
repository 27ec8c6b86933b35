"""From a `solvers.registry.Job` to a solver call and back to a `solvers.registry.Result`, one module
per family: `drl` (the training loop), `reference` (the NSGA search), `convex` (the per-slot baselines),
`heuristic` (closed-form policies) and `episodic` (a solve from a function that plays one episode).

Each adapter reads the method's record and passes its settings to the solver: the solvers never read
the registry. A method's `code` names its adapter, so the adapter's source enters that method's cache
key and no other's.
"""
