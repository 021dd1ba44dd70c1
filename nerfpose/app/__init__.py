"""The wiring, the top floor: the ``nerfpose`` command (:mod:`.cli`), the stage runner (:mod:`.pipeline`)
and the demo (:mod:`.demo`). It imports the stages; nothing below it imports from here."""
