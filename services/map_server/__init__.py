"""Map server: owns the coarse information map Phi_c and builds the fine map Phi_f (BL-ETO)."""
