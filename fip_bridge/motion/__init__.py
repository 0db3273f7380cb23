"""The motion layer: importers (BVH, ASF/AMC), retargeting to SMPL-24, resampling."""
