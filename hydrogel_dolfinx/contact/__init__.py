"""Contact between particles: the node-pair law of the paper (``node_pair``), its solver item
(``node_pair_item``), the interpenetration test (``overlap``) and the particle surfaces they
act on (``surface``)."""
