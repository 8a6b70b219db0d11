"""Pixel race-car simulator standing in for the modified TORCS of Chapter 5.

Importing this package is cheap; the pieces live in submodules:

* :mod:`environment.race.tracks` -- tracks as data, the two mirror tracks (Section 5.2);
* :mod:`environment.race.render` -- the batched driver's-view camera (Figure 5.1),
  drawing from the baked textures of :mod:`environment.race.textures` with the
  compiled loop of :mod:`environment.race.draw`;
* :mod:`environment.race.simulator` -- ``RaceBatch`` (batched physics, race
  signals, the measurements the Section 7.5 objective is made of), stepping
  the compiled substeps of :mod:`environment.race.physics`;
* :mod:`environment.race.reward` -- the envs' documented default reward;
* :mod:`environment.race.env` / :mod:`environment.race.vector` -- ``PixelRace-v0``
  as a Gymnasium env and vector env;
* :mod:`environment.race.driver` -- the built-in pure-pursuit driver (Section 7.2);
* :mod:`environment.race.capture` -- the Section 7.2 training images;
* :mod:`environment.race.zeromq.server` / :mod:`environment.race.zeromq.client` -- ZeroMQ
  race servers (Section 5.3.1), over :mod:`environment.race.zeromq.transport`;
* :mod:`environment.race.scr.server` / :mod:`environment.race.scr.client` -- TORCS's
  SCR protocol: a server for the kit's car and a Gymnasium env for any SCR
  server, over :mod:`environment.race.scr.protocol` and
  :mod:`environment.race.scr.sensors`;
* :mod:`environment.race.figures` -- Figures 5.1 and 5.2.

See ``environment/race/README.md`` for the model, units and wire messages.
"""
