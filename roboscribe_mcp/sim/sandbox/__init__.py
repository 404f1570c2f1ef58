"""The policy sandbox: `handle` is the worker's side of it, `child` the confined process that runs the policy.

`child.py` runs as a script (`python -I child.py CONFIG_JSON`) and is never imported by the trusted side.
"""
