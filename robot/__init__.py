"""The ground floor: the G1's config, its Pinocchio model, rotations, sole and support
geometry, and which ProxQP build runs. Every layer above asks these questions here."""
