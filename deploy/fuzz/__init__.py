"""The intake fuzzer: ``python -m deploy.fuzz`` (issue 13, "bad input costs nothing and changes
nothing").

Modules, pure first:

- `schema`: a message's fields as a `Spec` tree, read from the pydantic models;
- `strategies`: hypothesis strategies for fuzz cases, drawn from those specs: valid values
  (`valid`), bad ones (`bad`), one case of each kind (`cases`), bundled and anchored here;
- `payloads`: a case's bytes and attachment, and the contract's `verdict` on them;
- `targets`: the ports under fuzz, from the wiring table, with their rightful caller or
  publisher and what they may change; `tame`: valid requests kept cheap;
- `probes`: each domain's observable state; `deployment`: the deployment it runs against;
- `runner`: sends the cases and tallies the answers; `report`: the JSON and markdown report.
"""
