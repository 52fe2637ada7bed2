"""Tensordict key names, defined once and reused by the env, the datasets, the models and the losses."""

OBJECT = "object"  #: a_h, the object type the person picked this step, shape (B,)
ACTION = "action"  #: a_r, the location where the agent places the object, shape (B,)
ACTION_MASK = "action_mask"  #: vacant locations (a free place left), shape (B, L), bool
FREE = "free"  #: free places per location (its capacity less what it holds), shape (B, L), int
CORRECTION = "correction"  #: a_c, where the person wants the object (in ``next``; -1 before the first step)
RACK = "rack"  #: content of every place, location-major (presets.Places): 0 = free, o + 1 = object type o, shape (B, S); S = L with capacity 1
OCCUPANCY = "occupancy"  #: the true rack where a model is shown another (ModelConfig.rack); the vacancy mask reads it
REMAINING = "remaining"  #: count of not-yet-placed instances per object type, shape (B, O)
STEP_INDEX = "step_index"  #: t, placements made so far in this episode, shape (B,)
REWARD = "reward"  #: 1 if a_r == a_c else 0, shape (B, 1)
REGRET = "regret"  #: theta[a_h, a_c] - theta[a_h, a_r], shape (B,)
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"

THETA = "theta"  #: a true preference (O, L); accepted by the env's reset, never emitted as an observation
PREFERENCE_ID = "preference_id"  #: index of the preference within its split
MODE_ID = "mode_id"  #: index of the population mode the preference was drawn from
EPISODE_ID = "episode_id"  #: index of the episode among those of its preference
OBJECTS = "objects"  #: the N object instances of an episode; may be passed to reset, shape (B, N)

HISTORY = "history"  #: sub-tensordict of the last K steps, shape (B, K)
VALID = "valid"  #: False on left padding inside ``history`` (and past the episode's end inside ``future``)
FUTURE = "future"  #: sub-tensordict of this and the episode's later decisions (object, correction, valid), shape (B, N); only in the batches of a loss that reads it
THETA_HAT = "theta_hat"  #: a model's or agent's estimate of theta, shape (B, O, L)
LOGITS = "logits"  #: location logits, occupied locations at -inf, shape (B, L)
FEATURES = "features"  #: backbone output features, shape (B, D)
CONFIDENCE = "confidence"  #: the agent's probability that its action is the person's choice, shape (B,)
LEAKED_LABEL = "leaked_label"  #: the current decision's correction (B,), drawn already by the simulated person; read only by a psi trained with the authors' first-step padding, whose window of an episode's first decision holds it (issue 16, fact 1)
