"""The distributed runtime: worker processes, the Zenoh router and the supervising launcher."""
