"""benchmarks/compile_time.py: the start-up sum (the largest of three parallel compiles), and
a flag set that XLA refuses."""

from __future__ import annotations

from benchmarks import compile_time


def test_startup_counts_the_largest_of_the_parallel_compiles():
    phases = {"init_lower_s": 2.0, "iteration_lower_s": 3.0, "eval_lower_s": 1.0,
              "iteration_compile_s": 20.0, "eval_compile_s": 8.0, "init_s": 4.0}
    assert compile_time.startup_seconds(phases) == 26.0
    phases["eval_compile_s"] = 25.0
    assert compile_time.startup_seconds(phases) == 31.0
    phases["init_s"] = 27.0
    assert compile_time.startup_seconds(phases) == 33.0


def test_a_flag_set_xla_refuses_is_recorded_not_raised():
    result = compile_time.run_set("--xla_mjx_ur5_no_such_flag=1", [], iterations=1,
                                  timeout=120)
    assert result["xla_flags"] == "--xla_mjx_ur5_no_such_flag=1"
    assert result["error"].startswith("exit ")


def test_flag_sets_that_start_with_dashes_are_parsed_as_values():
    args = compile_time.build_parser().parse_args(
        ["--json", "out.json", "--xla-flags=default",
         "--xla-flags=--xla_gpu_autotune_level=0 --xla_gpu_enable_command_buffer="])
    assert args.xla_flags == ["default",
                              "--xla_gpu_autotune_level=0 --xla_gpu_enable_command_buffer="]
    assert compile_time.build_parser().parse_args(["--json", "x"]).xla_flags is None
