"""The analysis of recorded traffic, offline: decoding (`decode`), the log's completeness
(`audit`) and authenticity (`auth_verdicts`), the signal arrays of a log (`trace`), the launch
figures (`metrics`, `standstill`, `phase`) and the run report (`report`, `report_stops`,
`report_text`). It never starts a run."""
