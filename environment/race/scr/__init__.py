"""The race served over TORCS's SCR protocol: the protocol (:mod:`.protocol`), the sensors\n(:mod:`.sensors`), the UDP server (:mod:`.server`) and the Gymnasium client (:mod:`.client`)."""
