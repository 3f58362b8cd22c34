# The data of the paper's table (table_paper.yaml): the paper preset plus 100 validation sequences, which the
# Piecewise KF's R and the evaluations during training use (the paper has no val split).
extends: paper.yaml
disk:
  generator: {validation_sequences: 100}
