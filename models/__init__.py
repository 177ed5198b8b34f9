"""pwmp.models: learn normality offline.

Implicit piece-wise sparse polynomial residual generators (Alamir & Clavel): features
x = (q, q̇, q̈) (eq. 7), a set of sparse polynomials per axis fitted by Algorithm 1, the
residual e = min_k |τ − P_k(x)| (eq. 5) and the alarm threshold η of eq. (2).
"""

__version__ = "0.1.0"
