# The paper pipeline (Habineza et al. 2015) on a simulated rig, as make
# targets with real file dependencies: re-running after a change redoes only
# what is out of date.  Override RIG, SEED or OUT on the command line:
#   make paper RIG=pt230_94_ideal OUT=recordings/ideal
RIG  ?= pt230_94
SEED ?= 2015
OUT  ?= recordings/paper
MBW  := $(BIN)/mbwpipe

.PHONY: paper
paper: $(OUT)/params.json
	@echo "paper pipeline done: $(OUT)/"

# Sec. VI-B-1: characterisation (major and minor loops, multi-input run)
$(OUT)/characterization.mcap: $(STAMP) $(SOURCES) $(wildcard $(RIG))
	$(MBW) characterize --rig $(RIG) --seed $(SEED) -o $@

# Sec. IV / VI-B-2: identification of D, A, B, Gamma
$(OUT)/params.json: $(OUT)/characterization.mcap
	$(MBW) identify $< -o $@
