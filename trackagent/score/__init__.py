"""The score layer: ADD / ADI / ADD(-S) errors, AUC and VOCap, the records table of a run
(one exact format) and its summaries."""
