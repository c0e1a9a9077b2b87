# The two commands of the README. Both do all set-up on a fresh machine.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# One XLA thread per process and a persistent compilation cache (docs/study.md, "What
# makes a study fast").
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.jax_cache
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS ?= 0

.PHONY: test reproduce bench lint system-deps mutation docs docs-serve docs-results

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev,ray,web,docs,tasks]"
	touch $(STAMP)

# Xvfb and xdotool drive the real recorder window in the tests; chromium and postgresql
# the browser-demonstration tests (a real browser, a real PostgreSQL server).
system-deps:
	@missing=""; \
	command -v Xvfb >/dev/null || missing="$$missing xvfb"; \
	command -v xdotool >/dev/null || missing="$$missing xdotool"; \
	[ -x /usr/bin/chromium ] || missing="$$missing chromium"; \
	ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || missing="$$missing postgresql"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null) \
	      || echo "warning: could not install$$missing; the tests needing them will be skipped (and fail where CI is set)"; \
	  else echo "note: apt-get install$$missing to run the real-window, browser and PostgreSQL tests"; fi; \
	fi

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# The suite on every core, at most 4 (pytest-xdist; its work units: tests/conftest.py).
# TEST_WORKERS=0 runs it in this one process; `.venv/bin/pytest` alone does too.
TEST_WORKERS ?= auto
test: $(STAMP) system-deps
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest -n $(TEST_WORKERS) --maxprocesses=4 --dist loadgroup --no-loadscope-reorder

# The documentation site (Sphinx, MyST pages, furo); warnings are errors, as in
# tests/test_docs.py. docs-serve builds it, then serves it on localhost:$(DOCS_PORT).
DOCS_PORT ?= 8000
docs: $(STAMP)
	$(VENV)/bin/sphinx-build -E -W --keep-going -b html docs docs/_build/html

docs-serve: docs
	$(PY) -m http.server $(DOCS_PORT) --bind 127.0.0.1 --directory docs/_build/html

reproduce: $(STAMP)
	$(VENV)/bin/mixreplay study --preset paper --out runs/paper

# The documentation's results pages, written from run folders by `mixreplay report --docs`
# (docs/results/NAME.md and its figures in docs/results/NAME/): `make reproduce` makes
# runs/paper; runs/default is `--preset default`, runs/axes `--preset default --variants
# quality,alignment,budget`, runs/mixing `--preset default --variants mixing`,
# runs/paper-mixing `--preset paper --variants mixing`; runs/mountaincar, runs/lunar and
# runs/pointmaze `--preset NAME`; runs/mountaincar-mixing `--preset mountaincar --variants
# buffer,batch-exact,batch-bernoulli,schedule,priority`. A page's title is TITLE_NAME
# where set, else 'Results: NAME'. docs/results/claims.md: the paper's four claims in each run of OVERVIEW.
RESULTS ?= paper default axes mixing paper-mixing mountaincar lunar pointmaze mountaincar-mixing
OVERVIEW ?= paper default mountaincar lunar pointmaze
TITLE_mixing = Mixing axis, default protocol
TITLE_paper-mixing = Mixing axis, paper protocol
TITLE_mountaincar = MountainCarContinuous (gymnax, JAX-native): the mountaincar preset
TITLE_lunar = LunarLanderContinuous-v3: the lunar preset
TITLE_pointmaze = PointMaze_UMaze-v3: the pointmaze preset
TITLE_mountaincar-mixing = Mixing axis on MountainCarContinuous (gymnax)
docs-results: $(STAMP)
	@set -e; $(foreach r,$(RESULTS),$(VENV)/bin/mixreplay report runs/$(r) \
	  --docs docs/results/$(r).md $(if $(TITLE_$(r)),--title '$(TITLE_$(r))');)
	$(VENV)/bin/mixreplay report $(addprefix runs/,$(OVERVIEW)) --overview docs/results/claims.md

# The peers (mpe2, Stable-Baselines3) come with the bench extra; torch first, from
# the local CPU wheel, so nothing pulls a CUDA build. parity_lunar.py makes d3rlpy's own
# venv (benchmarks/.venv-d3rlpy) on first use: d3rlpy pins an older Gymnasium.
bench: $(STAMP)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[bench]"
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py
	$(PY) benchmarks/update_profile.py --xla-profile
	$(PY) benchmarks/mixing_update.py
	$(PY) benchmarks/study_wallclock.py
	$(PY) benchmarks/study_stages.py --preset quick
	$(PY) benchmarks/demos_throughput.py
	$(PY) benchmarks/planner.py
	$(PY) benchmarks/parity_lunar.py
	$(PY) benchmarks/cell_speed_tasks.py
	$(PY) benchmarks/web_load.py

# Mutation testing (slow; not part of `make test`): mutmut 3, configured in pyproject
# [tool.mutmut]. MUTANTS narrows the run (mutmut name globs); the default covers the
# verdict-deciding code: the report's statistics, claims (the cross-variant two too),
# collect, its tables, text lines, figures and whole reports, the mixing (whole module),
# the metrics, and ddpg's config, initialisation, targets, losses and acting.
# MUTMUT_CHILDREN: parallel mutants (1 on a 2-core machine). Scores per module:
# docs/development.md.
MUTMUT_CHILDREN ?= 1
MUTANTS ?= mixreplay.study.metrics.* mixreplay.data.mixing.* \
  $(foreach f,update td_target polyak q_values first_q gumbel_softmax init_learner act _optimizer \
    clip_by_norm_per_variable actor_logits _actor _critic,mixreplay.agent.ddpg.x_$(f)__mutmut_*) \
  mixreplay.agent.ddpg.xǁLearnerConfigǁ* \
  $(foreach f,collect _max_steps policy_view _source_mismatch _study_variants,mixreplay.study.report.loading.x_$(f)__mutmut_*) \
  $(foreach f,bootstrap_ci _nanmean _final _auc _final_of _volatility summary_table _welch \
    _finite_mean _episodes_to_threshold interpolated_episodes_to_threshold _first_half_auc \
    _one_sample,mixreplay.study.report.statistics.x_$(f)__mutmut_*) \
  $(foreach f,_fmt _verdict _not_testable claim_similar_success claim_faster_convergence \
    claim_fewer_steps claim_half_most_volatile check_claims,mixreplay.study.report.claims.x_$(f)__mutmut_*) \
  $(foreach f,claim_quality_speedup claim_alignment_dip _dip _groups _quality_key \
    _seed_values _paired _cross_variant_claims_here,mixreplay.study.report.variant_claims.x_$(f)__mutmut_*) \
  $(foreach f,_ci markdown_table variants_table _claim_rows _layout_lines axis_lines \
    _provenance_lines,mixreplay.study.report.tables.x_$(f)__mutmut_*) \
  $(foreach f,plot_metric plot_variants,mixreplay.study.report.figures.x_$(f)__mutmut_*) \
  $(foreach f,_policy_section write_report _variant_entries write_variants_report,mixreplay.study.report.writing.x_$(f)__mutmut_*) \
  $(foreach f,add_arguments run,mixreplay.study.report.cli.x_$(f)__mutmut_*) \
  mixreplay.study.report.claims.xǁClaimRecordǁ*
mutation: $(STAMP)
	$(PY) -m pip install -q -e ".[mutation]"
	nice -n 5 $(VENV)/bin/mutmut run --max-children $(MUTMUT_CHILDREN) $(foreach m,$(MUTANTS),"$(m)")
	$(PY) tools/mutation_scores.py $(foreach m,$(MUTANTS),"$(m)")
