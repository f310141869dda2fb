"""Pipeline stages: read inputs, call the core per case, write Parquet atomically.

Stages are imported from their modules (``crest.pipeline.simulate`` ...), so
importing one does not pull in the others.
"""
