"""`apor import parsec`: PARSEC's crowdsourced arrangements (kartikvrama/parsec) in APOR's layout.

One module per role, each a pure step, I/O only at the two ends:

    instances.py   PARSEC's fixed facts: container types, the 15 instances, households, Table II groups
    labels.py      reading labels/ (surface and object label files)
    reader.py      reading the per-user JSON files and the user log, every field checked
    build.py       raw users -> APOR records (catalog, profile, users, environments, arrangements,
                   the arrangements PARSEC's filter drops)
    scenarios.py   PARSEC's scenario rule (each kept arrangement the goal, seeded removal order)
    runner.py      read -> build -> write the folder through the exporter's atomic stages

The format is reconstructed from PARSEC's public loader code; README "PARSEC" says what is not yet
checked against the real files.
"""
