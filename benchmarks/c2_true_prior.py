"""The true C2 as a ``--prior`` file: ``--prior benchmarks/c2_true_prior.py:TRUE``.

A diagnosis only (it uses the true f): with it the untrained FLNet is C2's exact feedback
linearization in Algorithm 1 (zero corrections), the start of benchmarks/fixed_point.py.
"""

from flinn.systems import get_system

TRUE = get_system("c2")
