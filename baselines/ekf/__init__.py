"""The reference error-state EKF in J2000 (Lu, Yang, Zhou 2011, eqs. 3-16) and its RTS smoother."""
