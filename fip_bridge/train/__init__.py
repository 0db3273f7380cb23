"""The training layer: dataset builder, training, evaluation (imports motion, imu, model)."""
