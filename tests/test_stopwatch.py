from daqn import stopwatch


def test_a_stage_inside_another_pauses_it(monkeypatch):
    clock = iter([0.0, 0.0, 2.0, 5.0, 6.0, 6.5, 7.0, 9.0])  # the job starts at 0, is read at 9
    monkeypatch.setattr(stopwatch.time, "perf_counter", lambda: next(clock))
    stopwatch.start_job()
    with stopwatch.stage("DQN"):  # enters at 0
        with stopwatch.stage("evaluation"):  # 2 .. 5
            pass
        with stopwatch.stage("tracking"):  # 6 .. 6.5
            pass
    # leaves at 7
    spent = stopwatch.spent()
    assert (spent["DQN"], spent["evaluation"], spent["tracking"]) == (2.0 + 1.0 + 0.5, 3.0, 0.5)
    assert list(spent) == list(stopwatch.STAGES) and spent["data"] == 0.0
    assert spent["other"] == 9.0 - 7.0  # after the stages


def test_start_up_counts_once_per_process():
    stopwatch._started_once = False
    stopwatch.start_job()
    first = stopwatch.spent()["start-up"]
    stopwatch.start_job()
    assert first > 0 and stopwatch.spent()["start-up"] == 0.0
