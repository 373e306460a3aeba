"""Quasi-static protocols: the step controller (``stepping``), relaxation to a minimum
(``relaxation``), the compression run (``compression``) and ensembles of runs (``ensemble``)."""
