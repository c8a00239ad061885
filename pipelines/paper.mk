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
paper: $(OUT)/report.md $(OUT)/gap.json views
	@sed -n '/^## Table I/,/^Column/p' $(OUT)/report.md
	@sed -n '/^| reference | axis | /,/^$$/p' $(OUT)/report.md
	@sed -n '3p' $(OUT)/gap.md
	@echo "paper pipeline done: report in $(OUT)/report.md (its SVG figures beside it, report_*.svg), numbers in $(OUT)/metrics.json, gap in $(OUT)/gap.md (gap_*.svg)"

# Sec. VI-B-1: characterisation (major and minor loops, multi-input run; the
# standard suite adds holds and fast triangles)
$(OUT)/characterization.mcap: $(STAMP) $(SOURCES) $(wildcard $(RIG))
	$(MBW) characterize --rig $(RIG) --seed $(SEED) --suite $(SUITE) -o $@

# Sec. IV / VI-B-2: identification of D, A, B, Gamma
$(OUT)/params.json: $(OUT)/characterization.mcap
	$(MBW) identify $< -o $@

# Sec. V, VI-C, VI-D: compensated runs (triangles one axis at a time, the
# Lissajous scan), each beside the linear feedforward baseline; beyond the
# paper, the same at scan rates (100 Hz Lissajous, 25 Hz raster line)
$(OUT)/run.mcap: $(OUT)/params.json
	$(MBW) compensate $< --rig $(RIG) --seed $(SEED) --reference paper --reference fast --baseline linear -o $@

# Beyond the paper: the compensator with the diagnosed effects (gap.json below)
$(OUT)/run_augmented.mcap: $(OUT)/augmented.json
	$(MBW) compensate $< --compensator augmented --baseline none --rig $(RIG) --seed $(SEED) --reference paper --reference fast -o $@

# Table I and the tracking errors, as JSON and as a Markdown report with its figures (report_loops.svg,
# report_lissajous.svg, report_fast.svg: Fig. 6, 9, 10 and the scan rates; written by the same command)
$(OUT)/metrics.json $(OUT)/report.md &: $(OUT)/characterization.mcap $(OUT)/run.mcap $(OUT)/run_augmented.mcap
	$(MBW) evaluate $^ -o $(OUT)/metrics.json --report $(OUT)/report.md

# Beyond the paper: where the classical model misses the rig, which effect
# causes it, how far the gap shrinks once it is added (held-out); gap.md's figures gap_*.svg beside it
# (one run writes all three: a grouped target, so that make re-reads their times after it)
$(OUT)/gap.json $(OUT)/gap.md $(OUT)/augmented.json &: $(OUT)/characterization.mcap $(OUT)/params.json
	$(MBW) diagnose $< --params $(OUT)/params.json -o $(OUT)/gap.json --report $(OUT)/gap.md --augmented $(OUT)/augmented.json

# The blind check of the diagnosis: scenarios with withheld effects (compound: 0-3 effects at once, in
# forms drawn from several variants; BLIND_CAMPAIGN=single for one effect in the rig's default forms)
BLIND_TRIALS ?= 60
BLIND_CAMPAIGN ?= compound
BLIND_OUT ?= recordings/blind
.PHONY: blind
blind: $(BLIND_OUT)/blind.json
	@sed -n '3,8p' $(BLIND_OUT)/blind.md

$(BLIND_OUT)/blind.json: $(STAMP) $(SOURCES)
	$(MBW) blind --trials $(BLIND_TRIALS) --campaign $(BLIND_CAMPAIGN) -o $@ --report $(BLIND_OUT)/blind.md

# Views for the rerun viewer (rerun FILE.rrd): loops, signals, runs, the scan, the diagnosis
.PHONY: views
views: $(OUT)/characterization.rrd $(OUT)/run.rrd $(OUT)/gap.rrd

$(OUT)/%.rrd: $(OUT)/%.mcap
	$(MBW) view $< -o $@

$(OUT)/gap.rrd: $(OUT)/gap.json $(OUT)/characterization.mcap $(OUT)/params.json $(OUT)/augmented.json
	$(MBW) view $< --recording $(OUT)/characterization.mcap --params $(OUT)/params.json --augmented $(OUT)/augmented.json -o $@
