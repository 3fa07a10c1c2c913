"""Shipped test helpers: independent references that the tests and ``hidyn fuzz`` compare with.

:mod:`hidyn.testing.hqp_reference` is the full-space CVXPY/Clarabel reference of the cascade
(needs the ``reference`` extra: ``pip install hidyn[reference]``);
:mod:`hidyn.testing.naive_cascade` the straightforward cascade (SVD + one DAQP QP per level)
that ``hidyn bench hqp`` and ``hidyn fuzz`` compare with; :mod:`hidyn.testing.ulps` compares
two code paths' floating-point results to a few units in the last place. Nothing is
imported here, so ``import hidyn.testing`` does not need CVXPY.
"""
