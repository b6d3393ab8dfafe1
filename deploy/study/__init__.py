"""Studies: many missions (methods x seeds x configurations), run as Ray tasks, with statistics.

``python -m deploy.study run STUDY.toml`` (docs/studies.md). Modules:

- `spec`: study files and flags -> arms and `MissionSpec`s (pydantic, strict);
- `mission`: one mission, ``deploy/up.py`` in a fresh attempt directory -> a result record;
- `engines`: Ray tasks (embedded or a cluster) or a local thread pool;
- `runner`: submits, appends ``results.jsonl`` as missions finish, resumes, writes outputs;
- `stats` (pure): mean ± sample std, bootstrap intervals, paired differences, Wilcoxon;
- `table`: ``table.json`` / ``table.md``; `series` and `plots`: figures;
- `progress`: the live view (rich) or plain lines.
"""
