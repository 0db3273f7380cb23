"""fip-bridge: real-time full-body pose from six IMUs with Fast Inertial Poser."""

__version__ = "0.1.0"
