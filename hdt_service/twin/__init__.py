"""The live twin's wire contract and plumbing.

* :mod:`~hdt_service.twin.schema`: the messages (msgspec Structs, JSON on the wire, validation on decode);
  :mod:`~hdt_service.twin.schema_export` writes their JSON Schemas to ``docs/schemas/``.
* :mod:`~hdt_service.twin.keys`: the Zenoh key space ``hdt/<cell>/...``, built in one place.
* :mod:`~hdt_service.twin.bus`: sessions from settings, typed publish/subscribe, snapshot query, liveliness.
* :mod:`~hdt_service.twin.dispatch` / :mod:`~hdt_service.twin.queues`: a subscription's count, bound, decode,
  validate and dispatch path, and its drop-oldest queue and drop counters (no Zenoh).
* :mod:`~hdt_service.twin.state`: latest value, age, staleness and history per stream; the snapshot.
* :mod:`~hdt_service.twin.recording`: the JSON-lines recordings of ``clients/record.py``.
* :mod:`~hdt_service.twin.samples` / :mod:`~hdt_service.twin.testing`: example messages and loopback test helpers.

The services built on it are ``hdt serve twin`` (:mod:`hdt_service.services.twin`), ``hdt replay``
(:mod:`hdt_service.services.replay`) and ``hdt viz`` (:mod:`hdt_service.viz.live`).
"""
