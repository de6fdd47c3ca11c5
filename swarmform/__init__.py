"""swarmform: distributed rigid-formation flight with chance-constrained collision avoidance."""
