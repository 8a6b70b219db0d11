"""Process plumbing shared by the worlds' servers and robots: the ZeroMQ wire format\n(:mod:`.wire`) and child-process lifetime (:mod:`.lifecycle`)."""
