"""iLQR-based MPC for PX4 quadrotors (Ren et al., IJICS 2025) as an offboard controller service."""
__version__ = "0.1.0"
