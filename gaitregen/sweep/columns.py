"""What a sweep writes: the results file's name and metadata key, the per-cell run folder, and
the columns every results.parquet has."""

RESULTS_FILE = "results.parquet"
RUNS_SUBDIR = "runs"
METADATA_KEY = b"gaitregen.sweep"

RESULT_COLUMNS = {
    "cell": "id of the cell: SHA-256 (16 hex digits) of its variant and grid values",
    "variant": "the variant's name ('' without --variant)",
    "fell": "the run fell (gaitregen.contacts.FallDetector, or MuJoCo instability)",
    "fall_time": "[s] simulated time of the fall (null: no fall)",
    "fall_reason": "the fall detector's reason (null: no fall)",
    "impulse": "[N s] sum over the cell's pushes that started of force x duration",
    "delta_v": "[m/s] impulse / the robot model's total mass: the equivalent COM velocity change",
    "steps": "steps detected before the fall (or the end)",
    "regenerations": "regenerations whose new pattern was used (status 'ok ...')",
    "failed_regenerations": "regenerations that kept the last pattern (a /fault of a "
                            "gaitregen.regeneration.FAULT_KINDS kind)",
    "max_com_error": "[m] largest horizontal COM error, estimate vs reference, before the fall",
    "narrowest_step": "[m] the narrowest lateral distance between consecutive footsteps of any "
                      "new plan, its stance foot included, signed (below 0: crossing; null: no "
                      "plan)",
    "wall_time": "[s] wall time of the cell in its worker (load, run, trace); machine-dependent",
}
"""The columns every results.parquet has after its key columns -> meaning [unit]."""
