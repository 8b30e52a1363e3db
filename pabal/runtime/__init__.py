"""The runtime of both modes: each role's driver, the recorder and the clock; and for a cluster
the worker processes, the Zenoh router and the supervising launcher."""
