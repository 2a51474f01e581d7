"""SoftGPT dataset format v1: the one module that reads and writes every data file.

The contract is specified in ``datasets/FORMAT.md``. In short:

* one HDF5 file per dataset, root attributes for provenance, groups
  ``/{a}/{b}/episode_NNNNNN`` (``a/b`` = tool/shape for interaction and graph
  files, task/policy for evaluation files), per-frame datasets chunked one
  frame per chunk, compressed and fletcher32-checksummed;
* crash safety by construction: while a stage runs, every finished episode is
  its own small HDF5 file in ``OUT.h5.parts/``, written under a temporary name
  and ``os.replace``-d into place, so a kill -9 leaves either a whole episode
  or nothing; the final file is assembled under a temporary name and
  ``os.replace``-d over ``OUT.h5``, so ``OUT.h5`` is never half-written;
* a lock file refuses a second writer on the same output.

Modules: ``schema`` (fields, versions, provenance), ``reader`` (:class:`Dataset`),
``writer`` (:class:`DatasetWriter`, crash-safe parts), ``merge`` (validate, merge),
``goals`` (task goal banks). Stages import this package, not the modules.
"""
from softgpt_cli.dataformat.schema import (  # noqa: F401  (the public names every stage uses)
    COMPRESSION, FORMAT_NAME, FORMAT_VERSION, KINDS, PER_FRAME_CHUNK, SCHEMA, SUPPORTED_MAJOR,
    episode_name, file_sha256, git_commit, parent_record, provenance,
)
from softgpt_cli.dataformat.reader import Dataset, EpisodeRef, interaction_sources, open_dataset  # noqa: F401
from softgpt_cli.dataformat.writer import (DatasetWriter, settings_diff, split_episodes, split_seed,  # noqa: F401
                                         test_split, unfinished)
from softgpt_cli.dataformat.goals import GOAL_FIELDS, read_bank_record, write_bank  # noqa: F401
from softgpt_cli.dataformat.merge import merge, validate  # noqa: F401
