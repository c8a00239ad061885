# The paper pipeline (Habineza et al. 2015) on a simulated rig, as make
# targets with real file dependencies: re-running after a change redoes only
# what is out of date.  Override RIG, SEED or OUT on the command line:
#   make paper RIG=pt230_94_ideal OUT=recordings/ideal SUITE=paper
RIG  ?= pt230_94
SEED ?= 2015
SUITE ?= standard
OUT  ?= recordings/paper
MBW  := $(BIN)/mbwpipe

.PHONY: paper
paper: $(OUT)/report.md
	@sed -n '/^## Table I/,/^The last column/p' $(OUT)/report.md
	@echo "paper pipeline done: report in $(OUT)/report.md, figures in $(OUT)/metrics.json"

# Sec. VI-B-1: characterisation (major and minor loops, multi-input run; the
# standard suite adds holds and fast triangles)
$(OUT)/characterization.mcap: $(STAMP) $(SOURCES) $(wildcard $(RIG))
	$(MBW) characterize --rig $(RIG) --seed $(SEED) --suite $(SUITE) -o $@

# Sec. IV / VI-B-2: identification of D, A, B, Gamma
$(OUT)/params.json: $(OUT)/characterization.mcap
	$(MBW) identify $< -o $@

# Sec. V, VI-C, VI-D: compensated runs (triangles one axis at a time, the
# Lissajous scan), each beside the linear feedforward baseline
$(OUT)/run.mcap: $(OUT)/params.json
	$(MBW) compensate $< --rig $(RIG) --seed $(SEED) --reference paper --baseline linear -o $@

# Table I and the tracking errors, as JSON and as a Markdown report
$(OUT)/metrics.json: $(OUT)/characterization.mcap $(OUT)/run.mcap
	$(MBW) evaluate $^ -o $@ --report $(OUT)/report.md

$(OUT)/report.md: $(OUT)/metrics.json
