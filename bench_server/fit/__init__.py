"""Calibration of the bench plant to recorded runs (``bench-server fit``).

:mod:`.spec` (the spec file), :mod:`.paths` (where a parameter lives), :mod:`.recording`
(a recording on the cycle grid), :mod:`.problem` (candidates -> residuals), :mod:`.pool`
(in process, processes, Dask), :mod:`.solve` (the fit and its statistics), :mod:`.report`
(fitted configuration, figures), :mod:`.synthetic` (recordings made by the bench itself).
"""

#: the documented seed of ``bench fit`` and ``fit --synthetic``
SEED = 20261225
