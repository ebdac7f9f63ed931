"""
Deadlines of a realtime node, counted rather than hidden. No rclpy.

A realtime node is expected to give one fresh output per period (``1 / rate_hz``). A
:class:`DeadlineMonitor` counts, over the node's life:

* **outputs**, and the **achieved rate** between the first and the last;
* **missed periods**: periods without a fresh output. A gap of g between two outputs misses
  ``round(g / period) - 1`` periods (late outputs); an output made from stale inputs (a safe
  stop, a hold, the hover thrust) misses its own period (stale outputs);
* the **latency** of each output: from the stamp of the input it was computed from (the
  odometry) to its publication, with its 99th percentile over the last 10,000 outputs
  (computed afresh every ``PERCENTILE_REFRESH`` outputs: 0.1 s at 100 Hz).

:meth:`DeadlineMonitor.values` gives the figures as strings, for a status message.
"""

import numpy as np

WINDOW = 10_000
PERCENTILE_REFRESH = 10


class DeadlineMonitor:
    """Counts of one node's outputs against its period; see the module docstring."""

    def __init__(self, period_s):
        if not period_s > 0:
            raise ValueError(f'period_s must be > 0, got {period_s!r}')
        self.period_ns = int(round(period_s * 1e9))
        self.outputs = 0
        self.late = 0
        self.stale = 0
        self.first_ns = self.last_ns = None
        self._latency = np.zeros(WINDOW)
        self._n_latency = 0
        self._percentiles = {}          # (q, recent) -> (outputs when computed, value)

    @property
    def missed(self):
        """Periods without a fresh output, late or stale."""
        return self.late + self.stale

    def output(self, now_ns, input_stamp_ns=None, fresh=True):
        """Count an output published at ``now_ns``, computed from an input of that stamp."""
        if self.last_ns is not None:
            gap = now_ns - self.last_ns
            self.late += max(0, int(round(gap / self.period_ns)) - 1)
        else:
            self.first_ns = now_ns
        self.last_ns = now_ns
        self.outputs += 1
        if not fresh:
            self.stale += 1
        if input_stamp_ns is not None:
            self._latency[self._n_latency % WINDOW] = (now_ns - input_stamp_ns) * 1e-9
            self._n_latency += 1

    def silent(self, now_ns, periods=1.5):
        """Whether no output came for more than ``periods`` periods (or none ever came)."""
        return self.last_ns is None or now_ns - self.last_ns > periods * self.period_ns

    def rate_hz(self):
        """Return the outputs per second between the first and the last (NaN before two)."""
        if self.outputs < 2 or self.last_ns == self.first_ns:
            return float('nan')
        return (self.outputs - 1) / ((self.last_ns - self.first_ns) * 1e-9)

    def periods(self):
        """Return the periods so far: outputs plus the late ones."""
        return self.outputs + self.late

    def miss_fraction(self):
        """Missed periods over all periods so far (0 before any)."""
        return self.missed / self.periods() if self.periods() else 0.0

    def latency_s(self, q=99.0, recent=None):
        """
        Return the q-th percentile of the last outputs' latencies [s] (NaN without one).

        ``recent``: of the last ``recent`` outputs only (default: the whole window).
        """
        n = min(self._n_latency, WINDOW)
        if not n:
            return float('nan')
        # a percentile over thousands of latencies costs about 0.1 ms: computed afresh once
        # per PERCENTILE_REFRESH outputs, and at once while the window is young
        key = (q, recent)
        kept = self._percentiles.get(key)
        if kept is not None and self._n_latency - kept[0] < PERCENTILE_REFRESH \
                and self._n_latency > PERCENTILE_REFRESH:
            return kept[1]
        if recent is not None and recent < n:
            end = self._n_latency % WINDOW
            idx = (end - 1 - np.arange(recent)) % WINDOW
            value = float(np.percentile(self._latency[idx], q))
        else:
            value = float(np.percentile(self._latency[:n], q))
        self._percentiles[key] = (self._n_latency, value)
        return value

    def last_latency_s(self):
        """Return the latency of the last output [s] (NaN without one)."""
        if not self._n_latency:
            return float('nan')
        return float(self._latency[(self._n_latency - 1) % WINDOW])

    def values(self):
        """Return the figures as strings: outputs, rate, missed (late, stale), latencies."""
        return {'outputs': str(self.outputs), 'rate_hz': f'{self.rate_hz():.2f}',
                'missed_periods': str(self.missed), 'late_periods': str(self.late),
                'stale_periods': str(self.stale),
                'latency_ms': f'{1e3 * self.last_latency_s():.3f}',
                'latency_ms_p99': f'{1e3 * self.latency_s(99.0):.3f}'}


def replay(stamps_ns, period_s, fresh=None, latency_s=None):
    """
    Return a node's deadline figures from its output stamps, as a monitor would count them.

    ``fresh`` (per output, default all) and ``latency_s`` (per output, NaN where unknown) come
    from its status messages. The keys: ``outputs``, ``rate_hz``, ``missed``, ``late``,
    ``stale``, ``miss_pct`` and ``latency_ms_p99`` (NaN without latencies).
    """
    order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind='stable')
    monitor = DeadlineMonitor(period_s)
    fresh = np.ones(len(order), dtype=bool) if fresh is None else np.asarray(fresh)[order]
    stamps = np.asarray(stamps_ns, dtype=np.int64)[order]
    for t_ns, ok in zip(stamps.tolist(), fresh.tolist()):
        monitor.output(t_ns, None, ok)
    latency = (np.asarray(latency_s, dtype=float) if latency_s is not None
               else np.zeros(0))
    latency = latency[np.isfinite(latency)]
    return {'outputs': monitor.outputs, 'rate_hz': monitor.rate_hz(),
            'missed': monitor.missed, 'late': monitor.late, 'stale': monitor.stale,
            'miss_pct': 100.0 * monitor.miss_fraction(),
            'latency_ms_p99': float(np.percentile(latency, 99) * 1e3) if len(latency)
            else float('nan')}
