"""Post-processing of equilibrium states: network stress (``measure``), shear modulus
(``shear``), element fields (``fields``), facets (``facets``), centroid strain
(``centroids``), everything of one state (``state``) and statistics over runs
(``statistics``)."""
