"""Controllers: the augmented system of eq. 24, LQD (eqs. 31-33) and the CE/LQR baseline."""
