"""The learnability audit: per action, how much of the traversability label the majority rate, a linear
SVM, a nonlinear probe, the room's true geometry and the physics' own repeatability can account for.

`ladder.run_audit` runs the ladder; `probe.fit_probe` is the optax MLP; `oracle.oracle_labels` the
geometric oracle. `curiojax audit CONFIG` writes audit.json, audit.md and a ladder figure per action.
"""
from curiojax.audit.ladder import AuditConfig, RUNGS, audit_md, majority, repeatability, run_audit
from curiojax.audit.probe import ProbeConfig, fit_probe

__all__ = ["RUNGS", "AuditConfig", "ProbeConfig", "audit_md", "fit_probe", "majority", "repeatability", "run_audit"]
