"""The science of the pipeline, one subpackage per domain (tactile, dlo, report, logs)."""
