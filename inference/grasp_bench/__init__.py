"""`glh bench grasp`: the paper's §V experiments on the MuJoCo bench.

    glh bench grasp --preset table3 --json table3.json
    glh bench grasp --preset table3 --quick                 # CI smoke test
    glh bench grasp --approach human,admittance --objects seen --attempts 15

    runner.py   one attempt (human: edge.sim.episode; robots: SimWorld + predictor + HandController +
                SimHandDriver, lock-step, in-process) and the parallel run with a progress bar
    presets.py  table3, table4, robustness, hands, dataset-growth; demonstrations + training (cached)
    report.py   the table, per-object SR, PNG plots and flat JSON, from recorder.metrics
    cli.py      argparse `glh bench grasp`, main(argv) -> int

The metrics themselves live in recorder/metrics.py (they read recordings).
"""
