"""pwmp.models: learn normality offline, on a shared core.

Implicit piece-wise sparse polynomial residual generators (Alamir & Clavel): features
x = (q, q̇, q̈) (eq. 7), a set of sparse polynomials per axis fitted by Algorithm 1, the
residual e = min_k |τ − P_k(x)| (eq. 5) and the alarm threshold η of eq. (2).
``core`` holds what the offline and online paths share, ``sim`` the simulators,
``fit`` the learning.
"""
