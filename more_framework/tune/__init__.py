"""`more tune`: MoRE's edit settings chosen from held-out editing data only (:mod:`.run` runs the candidates,
:mod:`.select` is the rule)."""
