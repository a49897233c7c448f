"""PARSEC's code-form LLM baselines, reimplemented from its description (kartikvrama/parsec, MIT);
their prompt texts are PARSEC's own, read at run time from a verified PARSEC checkout
(apor.parsec.source), never copied into APOR:

    scene.py    readable labels for ids, code-form lists, `pick_and_place` lines, states
    texts.py    PARSEC's texts: where PARSEC keeps each one, read with `ast` from the checkout
    prompts.py  the messages of CSLM (rules -> merge -> placement completion), TidyBot-Random
                (one demonstration's summary -> placement completion) and APRICOT-NI
                (preference -> plan)
    parse.py    reading the answers: first lines, the merged summary, the preference, the
                `pick_and_place` lines, and which surface each object got
    steps.py    the plain-text LLM requests (memoised, timed) and the per-scenario run

scene, prompts and parse are pure functions; the registry adapters are eval/models/contextsortlm.py,
tidybot_random.py and apricot_ni.py. An object an answer leaves out, or sends to a receptacle
that names no surface, has no prediction, which the scorer counts wrong (on APOR, UNPLACED is
an explicit receptacle: silence is not an abstention).
"""
