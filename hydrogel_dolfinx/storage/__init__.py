"""Results on disk: run directories with atomic writes and checkpoints (``rundir``) and
ParaView series of element fields (``paraview``)."""
