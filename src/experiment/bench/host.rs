//! What the host took from this machine while the bench ran: on a virtual machine the
//! hypervisor may run other guests on its cores ("steal time", counted by Linux in
//! `/proc/stat`), and every timing of that sitting is then slower and noisier, the two-thread
//! cases most (a step waits for its slowest unit). `rpb bench` reports the share so that a
//! reader can tell a contended sitting. It does not see everything: a neighbour on the
//! other hardware thread of the same core slows this one without any steal, which the
//! multiply-add probe's rate ([`super::probe`]) shows instead.

/// The machine's CPU time so far, summed over its CPUs, in the kernel's clock ticks: the time
/// its CPUs had work (running it or, for `steal`, waiting while the hypervisor ran something
/// else) and the part of it stolen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CpuTimes {
    pub busy: u64,
    pub steal: u64,
}

impl CpuTimes {
    /// Now, from `/proc/stat`; `None` where it cannot be read (not Linux, no procfs).
    pub fn now() -> Option<Self> {
        Self::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// From the text of `/proc/stat`: its first line, `cpu  user nice system idle iowait irq
    /// softirq steal guest guest_nice`; busy is all but idle and iowait (guest time is already
    /// inside user and nice, so it is not added again). `None` unless that line is there with
    /// at least the eight fields up to steal.
    pub fn parse(stat: &str) -> Option<Self> {
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let fields: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        if fields.len() < 8 {
            return None;
        }
        Some(Self {
            busy: fields[..8].iter().sum::<u64>() - fields[3] - fields[4],
            steal: fields[7],
        })
    }

    /// The share of the busy time from `self` to `later` that was stolen; `None` if the CPUs
    /// had no work between (or the counters went back).
    pub fn steal_share(&self, later: &Self) -> Option<f64> {
        let busy = later.busy.checked_sub(self.busy)?;
        let steal = later.steal.checked_sub(self.steal)?;
        (busy > 0).then(|| steal as f64 / busy as f64)
    }
}

/// The report's line on the host's share, from readings before and after the run.
pub fn steal_line(before: Option<CpuTimes>, after: Option<CpuTimes>) -> String {
    match before.zip(after).and_then(|(b, a)| b.steal_share(&a)) {
        Some(share) => format!(
            "host: {:.1} % of the time this machine's CPUs had work went to others on the host \
             during the run (steal time, /proc/stat); a machine of its own shows 0 %, and a \
             sitting with more is slower and noisier, its two-thread cases most (0 % does not \
             prove a quiet sitting: a neighbour on the same physical core slows this one \
             unseen here; the probe's rate shows it)\n",
            100.0 * share
        ),
        None => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAT: &str = "cpu  3816230 269 234196 2545428 12454 0 4093 38985 0 0\n\
                        cpu0 1908115 134 117098 1272714 6227 0 2046 19492 0 0\n\
                        intr 123\n";

    #[test]
    fn the_first_cpu_line_gives_the_busy_time_and_the_steal() {
        let t = CpuTimes::parse(STAT).unwrap();
        assert_eq!(t.steal, 38985);
        assert_eq!(t.busy, 3816230 + 269 + 234196 + 4093 + 38985);
    }

    #[test]
    fn a_line_too_short_or_not_numbers_is_no_reading() {
        assert_eq!(CpuTimes::parse("cpu  1 2 3 4 5 6 7\n"), None);
        assert_eq!(CpuTimes::parse("cpu  1 2 x 4 5 6 7 8\n"), None);
        assert_eq!(CpuTimes::parse("cpu0 1 2 3 4 5 6 7 8\n"), None);
        assert_eq!(CpuTimes::parse(""), None);
    }

    #[test]
    fn the_share_is_steal_over_busy_time_between_two_readings() {
        let a = CpuTimes {
            busy: 1000,
            steal: 10,
        };
        let b = CpuTimes {
            busy: 3000,
            steal: 110,
        };
        assert_eq!(a.steal_share(&b), Some(0.05));
        assert_eq!(a.steal_share(&a), None);
        assert_eq!(b.steal_share(&a), None);
        assert!(steal_line(Some(a), Some(b)).starts_with("host: 5.0 % of the time "));
        assert_eq!(steal_line(None, Some(b)), "");
    }

    /// On Linux the machine's own counters read, and time moves on.
    #[cfg(target_os = "linux")]
    #[test]
    fn this_machine_reads() {
        let a = CpuTimes::now().expect("/proc/stat");
        assert!(a.busy > 0 && a.steal <= a.busy);
    }
}
