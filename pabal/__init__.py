"""PABAL: Parallel Asynchronous Buffer-Actor-Learner training with DSAC.

Importing `pabal` is cheap: it pulls in neither torch, libsumo nor zenoh. The algorithm lives in
`pabal.algo`, the roles in `pabal.roles`, the merge environment in `pabal.env` and the safety
shield in `pabal.shield`.
"""

__version__ = "0.1.0"
