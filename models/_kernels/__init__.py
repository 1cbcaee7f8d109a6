"""Compiled inner loops, a module each; the public modules call them and never expose them.

* `counting_pass`    `count_rows` and `close_trips`: telemetry rows to transition counts
                     (docs/model.md, sections 1 and 3), with the frame-error codes and what
                     each reports
* `exit_solver`      `solve_exits`: the O(D) exit quantities of the birth-death chain (eq. 12-15)
* `lanczos`          `lanczos`: the Jacobi matrix of a discrete measure, for the Gauss rules
                     of the posterior (docs/model.md, section 10)
* `path_simulation`  `simulate_paths`: Monte Carlo trips of the chain

Each kernel is a plain, typed Python function compiled with numba and called through a typed
alias at the bottom of its module. Kernels report problems through integer codes (numba cannot
raise rich exceptions cheaply); a kernel's module keeps its codes beside what they mean and
turns them into `models.errors` exceptions.

Each module is self-contained: its kernels and every global they use. numba compiles globals in
as constants and keeps a cached kernel (`cache=True`) until the kernel's own file changes, so a
constant taken from another file could change under a stale cached kernel. That is why the two
kernels of the counting pass, which share its per-trip layout, share a module.
"""
