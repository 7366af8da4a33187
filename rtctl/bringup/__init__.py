"""Bringing up the real card: the link probe, commissioning (mapping, signs, encoder scales)
and the start-up exchange they share (:mod:`.bringup_link`)."""
