"""The paper's evaluation, apart from the rig: `hil reproduce` (Figs. 1-3, 5-6 and the comparison
table), `hil bench` (the TCU's parts and the rig's speed) and their synthetic data and baselines.

The rig (every other `hil` module except the command line) never imports this package; a test
checks it on the import graph. Modules:

- `config`, `records`, `batches`, `figures`, `launch`, `table`, `reproduce`: `hil reproduce`;
- `identdata`: seeded synthetic data for the estimator and the identification;
- `kisspoint_lm`: the Levenberg-Marquardt baseline of the identification;
- `bench`, `bench_mpc`, `bench_speed`: `hil bench`.
"""
