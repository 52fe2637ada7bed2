"""The live assistant: the adapting agent as a per-person session object (:mod:`.session`), its SQLite record
(:mod:`.store`), the web app (:mod:`.app`), simulated people over HTTP (:mod:`.clients`) and the export of recorded
sessions as a dataset (:mod:`.export`). It sits above agents, checkpoint and evaluation and below nothing:
studies and report never import it."""

from .session import SESSION_METHODS, Assistant, Proposal, Session, SessionError, Step

__all__ = ["SESSION_METHODS", "Assistant", "Proposal", "Session", "SessionError", "Step"]
