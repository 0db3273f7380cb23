"""The body layer: joint tables, rotations, coordinate frames, kinematics, body shapes."""
