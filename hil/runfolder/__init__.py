"""A run folder's records, written by the runs and read by the analysis: its place and
``scenario.json`` (`layout`), ``provenance.json`` (`provenance`) and its copy of the DBC
(`dbc`)."""
