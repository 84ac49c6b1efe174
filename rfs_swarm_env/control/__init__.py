"""Controllers: RFS-MPC (central and decentralized) and reference policies."""
