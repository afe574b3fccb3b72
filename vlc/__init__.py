"""The UAV-MIMO-VLC system model, the MDP and the allocators (pure: no I/O, no clocks)."""
