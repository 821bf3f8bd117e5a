"""multicup robot bridge: reachability (Pinocchio), messages, the Zenoh bridge, simulated
arm and valve controllers, and the audit log."""
