"""Goal allocation: the energy model, the GNN allocator and its baselines."""
