"""The race served over ZeroMQ (Section 5.3.1): the server process (:mod:`.server`), its\nGymnasium client (:mod:`.client`) and the request/reply transport both use (:mod:`.transport`)."""
