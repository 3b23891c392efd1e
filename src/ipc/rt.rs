//! Real-time setup of the haptic process (`hfguide haptic --realtime`) and CPU placement of
//! the planner (`hfguide serve --threads N --avoid-cpu CPU`), with `libc` (Linux).
//!
//! Every step reports what it did or why it was not permitted ([`Step`]); a refused step is
//! skipped and the process goes on without it. The steps of [`RealtimeConfig::apply`]:
//!
//! 1. pin the calling thread to one CPU (`sched_setaffinity`);
//! 2. `mlockall`: first `MCL_CURRENT` (locks and faults in everything mapped now: code,
//!    heap, the statistics buffers), then `MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT` (later
//!    mappings are locked as they are touched). `MCL_FUTURE` without `MCL_ONFAULT` would
//!    fault in and lock the whole of every mapping made later, and the planner's field
//!    segment (tens to hundreds of MB, all sample slots) is mapped by the subscriber inside
//!    the loop, at the first sample from a new segment: a stall of many milliseconds in one
//!    tick. With a finite `RLIMIT_MEMLOCK` and no `CAP_IPC_LOCK`, `MCL_FUTURE` is left out
//!    (a later mapping beyond the limit would fail).
//! 3. pre-fault the stack (a 256 KiB frame written once);
//! 4. `SCHED_FIFO` at the configured priority (`pthread_setschedparam` on the loop thread);
//! 5. timer slack 1 ns (`prctl(PR_SET_TIMERSLACK)`; real-time threads have none anyway).
//!
//! [`sleep_until`] sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` (no
//! drift from relative sleeps) until `spin` before the deadline and spins the rest.

use std::time::{Duration, Instant};

/// One setup step and its outcome.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Step {
    /// What was attempted (`sched_fifo`, `mlockall`, `cpu_affinity`, ...).
    pub step: &'static str,
    /// Whether it was done.
    pub granted: bool,
    /// What was done, or why not.
    pub detail: String,
}

impl Step {
    fn ok(step: &'static str, detail: String) -> Step {
        Step {
            step,
            granted: true,
            detail,
        }
    }

    fn refused(step: &'static str, detail: String) -> Step {
        Step {
            step,
            granted: false,
            detail,
        }
    }
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// The CPUs this process may run on (`sched_getaffinity`), ascending.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity writes at most its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Restricts the calling thread (and the threads it starts later) to `cpus`.
pub fn set_affinity(cpus: &[usize]) -> Result<(), String> {
    if cpus.is_empty() {
        return Err("no CPU left".into());
    }
    // SAFETY: as above.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(format!("CPU {c} is out of range"));
            }
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(errno_text());
        }
    }
    Ok(())
}

/// Pins the calling thread to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Step {
    let allowed = allowed_cpus();
    if !allowed.contains(&cpu) {
        return Step::refused(
            "cpu_affinity",
            format!("CPU {cpu} is not among the allowed CPUs {allowed:?}; not pinned"),
        );
    }
    match set_affinity(&[cpu]) {
        Ok(()) => Step::ok("cpu_affinity", format!("pinned to CPU {cpu}")),
        Err(e) => Step::refused(
            "cpu_affinity",
            format!("sched_setaffinity(CPU {cpu}) not permitted: {e}; not pinned"),
        ),
    }
}

/// The CPUs of the process: its main thread's (`sched_getaffinity` of the process id),
/// ascending; the calling thread's when that cannot be read.
pub fn process_cpus() -> Vec<usize> {
    // SAFETY: as in `allowed_cpus`.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let pid = libc::getpid();
        if libc::sched_getaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return allowed_cpus();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Keeps the calling thread (and every thread it starts later) off `cpu`. A thread that
/// inherited a mask of `cpu` alone (started by a thread pinned there) moves to the
/// process's other CPUs (its main thread's mask: never beyond what the process was given,
/// by `taskset` say).
pub fn avoid_cpu(cpu: usize) -> Step {
    let allowed = allowed_cpus();
    let without =
        |cpus: Vec<usize>| -> Vec<usize> { cpus.into_iter().filter(|&c| c != cpu).collect() };
    let mut rest = without(allowed.clone());
    if rest.is_empty() {
        rest = without(process_cpus());
    }
    if rest.is_empty() {
        return Step::refused(
            "cpu_affinity",
            format!("CPU {cpu} is the only allowed CPU; not moved off it"),
        );
    }
    if !allowed.contains(&cpu) {
        return Step::ok(
            "cpu_affinity",
            format!("CPU {cpu} is not allowed anyway; running on {allowed:?}"),
        );
    }
    match set_affinity(&rest) {
        Ok(()) => Step::ok("cpu_affinity", format!("running on CPUs {rest:?}")),
        Err(e) => Step::refused(
            "cpu_affinity",
            format!("sched_setaffinity({rest:?}) not permitted: {e}"),
        ),
    }
}

/// Whether the process has `CAP_IPC_LOCK` (effective).
fn has_cap_ipc_lock() -> bool {
    const CAP_IPC_LOCK: u32 = 14;
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << CAP_IPC_LOCK) != 0)
}

/// Locks memory (see the module documentation).
pub fn lock_memory() -> Step {
    // SAFETY: getrlimit / setrlimit / mlockall take plain values.
    unsafe {
        let mut lim: libc::rlimit = std::mem::zeroed();
        libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim);
        if lim.rlim_cur != libc::RLIM_INFINITY && lim.rlim_max == libc::RLIM_INFINITY {
            lim.rlim_cur = libc::RLIM_INFINITY;
            libc::setrlimit(libc::RLIMIT_MEMLOCK, &lim);
            libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim);
        }
        let unlimited = lim.rlim_cur == libc::RLIM_INFINITY || has_cap_ipc_lock();
        if libc::mlockall(libc::MCL_CURRENT) != 0 {
            let e = errno_text();
            return Step::refused(
                "mlockall",
                format!(
                    "mlockall(MCL_CURRENT) not permitted: {e} (RLIMIT_MEMLOCK {}; needs \
                     CAP_IPC_LOCK or `ulimit -l unlimited`); memory not locked",
                    limit_text(lim.rlim_cur)
                ),
            );
        }
        if !unlimited {
            return Step::ok(
                "mlockall",
                format!(
                    "MCL_CURRENT only: RLIMIT_MEMLOCK is {} and there is no CAP_IPC_LOCK, so \
                     MCL_FUTURE would make later field mappings fail",
                    limit_text(lim.rlim_cur)
                ),
            );
        }
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) != 0 {
            let e = errno_text();
            return Step::ok(
                "mlockall",
                format!("MCL_CURRENT (MCL_FUTURE | MCL_ONFAULT not permitted: {e})"),
            );
        }
        Step::ok(
            "mlockall",
            "MCL_CURRENT, then MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT".to_string(),
        )
    }
}

fn limit_text(v: libc::rlim_t) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".into()
    } else {
        format!("{} KiB", v / 1024)
    }
}

/// Writes `bytes` of stack once so that the loop never faults on a fresh stack page.
#[inline(never)]
pub fn prefault_stack() -> Step {
    const BYTES: usize = 256 * 1024;
    let mut buf = [0u8; BYTES];
    for i in (0..BYTES).step_by(4096) {
        // SAFETY: in bounds; volatile so that the writes are not elided.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
    Step::ok("prefault_stack", format!("{} KiB of stack", BYTES / 1024))
}

/// Writes one byte of every page of `buf` (its current value) so that it is resident.
///
/// # Safety
/// Every byte of `buf` must be initialised: `T` has no padding bytes (integers, floats and
/// arrays of them), since the byte of each page is read as a `u8`.
pub unsafe fn prefault<T: Copy>(buf: &mut [T]) {
    let bytes = std::mem::size_of_val(buf);
    let p = buf.as_mut_ptr() as *mut u8;
    for i in (0..bytes).step_by(4096) {
        // SAFETY: in bounds of `buf`; the byte is written back unchanged.
        unsafe { std::ptr::write_volatile(p.add(i), std::ptr::read_volatile(p.add(i))) };
    }
}

/// Writes a zero byte into every page of an uninitialised buffer (e.g. a vector's spare
/// capacity) so that it is resident.
pub fn prefault_uninit<T>(buf: &mut [std::mem::MaybeUninit<T>]) {
    let bytes = std::mem::size_of_val(buf);
    let p = buf.as_mut_ptr() as *mut u8;
    for i in (0..bytes).step_by(4096) {
        // SAFETY: in bounds of `buf`, whose contents are uninitialised anyway.
        unsafe { std::ptr::write_volatile(p.add(i), 0) };
    }
}

/// `SCHED_FIFO` at `priority` for the calling thread.
pub fn set_fifo(priority: i32) -> Step {
    // SAFETY: plain calls on the current thread.
    unsafe {
        let lo = libc::sched_get_priority_min(libc::SCHED_FIFO);
        let hi = libc::sched_get_priority_max(libc::SCHED_FIFO);
        if priority < lo || priority > hi {
            return Step::refused(
                "sched_fifo",
                format!("priority {priority} is outside SCHED_FIFO's {lo}..={hi}; not set"),
            );
        }
        let param = libc::sched_param {
            sched_priority: priority,
        };
        let rc = libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param);
        if rc != 0 {
            let e = std::io::Error::from_raw_os_error(rc);
            let mut lim: libc::rlimit = std::mem::zeroed();
            libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim);
            return Step::refused(
                "sched_fifo",
                format!(
                    "SCHED_FIFO {priority} not permitted: {e} (RLIMIT_RTPRIO {}; needs \
                     CAP_SYS_NICE, `ulimit -r {priority}` or a cgroup with real-time \
                     runtime); running under the normal scheduler",
                    if lim.rlim_cur == libc::RLIM_INFINITY {
                        "unlimited".to_string()
                    } else {
                        lim.rlim_cur.to_string()
                    }
                ),
            );
        }
    }
    Step::ok("sched_fifo", format!("SCHED_FIFO priority {priority}"))
}

/// Puts the calling thread under the normal scheduler (`SCHED_OTHER`), whatever policy it
/// inherited from the thread that started it (lowering a thread's policy needs no
/// privilege). A helper thread of a real-time loop must not share the loop's real-time
/// priority: on the loop's CPU it would run until it blocks.
pub fn normal_scheduling() -> Step {
    // SAFETY: plain calls on the current thread.
    unsafe {
        let mut policy = 0;
        let mut param: libc::sched_param = std::mem::zeroed();
        if libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) == 0
            && !matches!(policy, libc::SCHED_FIFO | libc::SCHED_RR)
        {
            return Step::ok("sched_other", "already under the normal scheduler".into());
        }
        let param = libc::sched_param { sched_priority: 0 };
        let rc = libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param);
        if rc != 0 {
            let e = std::io::Error::from_raw_os_error(rc);
            return Step::refused("sched_other", format!("SCHED_OTHER not set: {e}"));
        }
    }
    Step::ok("sched_other", "moved to the normal scheduler".into())
}

/// The calling thread's scheduling policy and priority, e.g. `SCHED_FIFO 80`.
pub fn current_policy() -> String {
    // SAFETY: plain out-parameters.
    unsafe {
        let mut policy = 0;
        let mut param: libc::sched_param = std::mem::zeroed();
        if libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) != 0 {
            return "unknown".into();
        }
        let name = match policy {
            libc::SCHED_FIFO => "SCHED_FIFO",
            libc::SCHED_RR => "SCHED_RR",
            libc::SCHED_OTHER => "SCHED_OTHER",
            libc::SCHED_BATCH => "SCHED_BATCH",
            libc::SCHED_IDLE => "SCHED_IDLE",
            _ => "other",
        };
        format!("{name} {}", param.sched_priority)
    }
}

/// Timer slack of 1 ns for the calling thread.
pub fn timer_slack() -> Step {
    const PR_SET_TIMERSLACK: libc::c_int = 29;
    // SAFETY: prctl with integer arguments.
    let rc = unsafe { libc::prctl(PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc != 0 {
        Step::refused(
            "timer_slack",
            format!("PR_SET_TIMERSLACK: {}", errno_text()),
        )
    } else {
        Step::ok("timer_slack", "1 ns".into())
    }
}

/// Time stolen from `cpu` (or from all CPUs with `None`) by the hypervisor so far
/// (`/proc/stat`'s steal column), in milliseconds: while a virtual CPU is stolen nothing
/// runs on it, whatever its scheduling policy.
pub fn steal_ms(cpu: Option<usize>) -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let key = match cpu {
        Some(c) => format!("cpu{c}"),
        None => "cpu".to_string(),
    };
    let line = stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some(key.as_str()))?;
    let steal: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    Some(steal * 1e3 / hz)
}

/// What `--realtime` asks for.
#[derive(Clone, Debug)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority.
    pub priority: i32,
    /// CPU to pin the loop thread to (`None`: do not pin).
    pub cpu: Option<usize>,
    /// Lock memory.
    pub mlock: bool,
}

/// The outcome of [`RealtimeConfig::apply`].
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RealtimeReport {
    /// Whether every step was granted.
    pub granted: bool,
    /// Whether `SCHED_FIFO` was granted.
    pub sched_fifo: bool,
    /// The loop thread's policy after the setup (e.g. `SCHED_FIFO 80`).
    pub policy: String,
    /// The steps.
    pub steps: Vec<Step>,
}

impl RealtimeReport {
    /// One line per refused step (empty if all were granted).
    pub fn refused(&self) -> impl Iterator<Item = &Step> {
        self.steps.iter().filter(|s| !s.granted)
    }
}

impl RealtimeConfig {
    /// Applies the setup to the calling thread (the loop thread): affinity, memory lock,
    /// stack, scheduler, timer slack.
    pub fn apply(&self) -> RealtimeReport {
        let mut steps = Vec::new();
        if let Some(cpu) = self.cpu {
            steps.push(pin_to_cpu(cpu));
        }
        if self.mlock {
            steps.push(lock_memory());
        }
        steps.push(prefault_stack());
        let fifo = set_fifo(self.priority);
        let sched_fifo = fifo.granted;
        steps.push(fifo);
        steps.push(timer_slack());
        RealtimeReport {
            granted: steps.iter().all(|s| s.granted),
            sched_fifo,
            policy: current_policy(),
            steps,
        }
    }
}

/// The default CPU of the loop: the last allowed one (serve keeps off it with
/// `--avoid-cpu`).
pub fn default_loop_cpu() -> Option<usize> {
    allowed_cpus().last().copied()
}

fn timespec_now() -> libc::timespec {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-parameter.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts
}

fn add_ns(ts: libc::timespec, ns: u64) -> libc::timespec {
    let total = ts.tv_nsec as u64 + ns;
    libc::timespec {
        tv_sec: ts.tv_sec + (total / 1_000_000_000) as libc::time_t,
        tv_nsec: (total % 1_000_000_000) as libc::c_long,
    }
}

/// Sleeps until `spin` before `deadline` (absolute `clock_nanosleep` on the monotonic
/// clock, the clock of [`Instant`] on Linux), then spins until the deadline.
pub fn sleep_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        let wake_in = deadline - now - spin;
        let target = add_ns(timespec_now(), wake_in.as_nanos() as u64);
        loop {
            // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &target,
                    std::ptr::null_mut(),
                )
            };
            if rc != libc::EINTR {
                break;
            }
        }
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// The schedule of a periodic real-time loop: deadlines one period apart, each waited for
/// with [`sleep_until`]; a loop that falls more than 20 periods behind (the process was
/// stopped) starts a new schedule instead of bursting to catch up. `hfguide haptic` and the
/// lateness bench's do-nothing baseline both tick by it.
#[derive(Clone, Copy, Debug)]
pub struct Schedule {
    period: Duration,
    spin: Duration,
    deadline: Instant,
}

impl Schedule {
    /// The first deadline one period from now.
    pub fn new(period: Duration, spin: Duration) -> Schedule {
        Schedule {
            period,
            spin,
            deadline: Instant::now() + period,
        }
    }

    /// Waits for the next deadline; returns how late the wake-up was, in nanoseconds.
    pub fn wait(&mut self) -> u64 {
        sleep_until(self.deadline, self.spin);
        let now = Instant::now();
        let late = now.saturating_duration_since(self.deadline).as_nanos() as u64;
        self.deadline += self.period;
        if now > self.deadline + 20 * self.period {
            self.deadline = now + self.period;
        }
        late
    }
}

/// The CPU this thread is pinned to within a process that has more (a servo thread the
/// application pinned), if any.
pub fn pinned_within_process() -> Option<usize> {
    pinned_cpu().filter(|_| process_cpus().len() > 1)
}

/// The CPU this thread is pinned to, if it is allowed exactly one.
pub fn pinned_cpu() -> Option<usize> {
    let allowed = allowed_cpus();
    match allowed[..] {
        [cpu] => Some(cpu),
        _ => None,
    }
}

/// Faults in (for writing) every page of the mapping `[start, end)` of this process
/// without changing its contents: `madvise(MADV_POPULATE_WRITE)` (Linux 5.14), or, where
/// that is refused, an atomic `fetch_or(0)` on one word of every page (safe even on words
/// that other processes update atomically). Returns the bytes touched.
///
/// # Safety
/// `[start, end)` must lie inside one writable mapping of this process (as
/// [`mapping_range`] reports it) for the whole call; `start` is rounded down to its page.
pub unsafe fn populate_write(start: usize, end: usize) -> Result<usize, String> {
    let page = 4096usize;
    let start = start & !(page - 1);
    if end <= start {
        return Ok(0);
    }
    let len = end - start;
    // SAFETY: the range is a mapping of this process (the caller found it in
    // /proc/self/maps); MADV_POPULATE_WRITE does not change its contents.
    let rc = unsafe { libc::madvise(start as *mut libc::c_void, len, libc::MADV_POPULATE_WRITE) };
    if rc == 0 {
        return Ok(len);
    }
    let why = errno_text();
    if std::io::Error::last_os_error().raw_os_error() != Some(libc::EINVAL) {
        return Err(format!("madvise(MADV_POPULATE_WRITE): {why}"));
    }
    for a in (start..end).step_by(page) {
        // SAFETY: `a` is page aligned inside a writable mapping; fetch_or(0) leaves the
        // word's value unchanged and is atomic with respect to other atomic updates.
        unsafe {
            (*(a as *const std::sync::atomic::AtomicU64))
                .fetch_or(0, std::sync::atomic::Ordering::Relaxed)
        };
    }
    Ok(len)
}

/// The mapping of this process that contains `addr`: `(start, end, writable)`.
pub fn mapping_range(addr: usize) -> Option<(usize, usize, bool)> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    for line in maps.lines() {
        let mut it = line.split_whitespace();
        let (lo, hi) = it.next()?.split_once('-')?;
        let perms = it.next().unwrap_or("");
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        if (lo..hi).contains(&addr) {
            return Some((lo, hi, perms.starts_with("rw")));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_report_and_sleep_until_never_returns_early() {
        let cpus = allowed_cpus();
        assert!(!cpus.is_empty());
        let s = prefault_stack();
        assert!(s.granted);
        let mut v = vec![0u8; 100_000];
        // SAFETY: u8 has no padding; the vector is initialised.
        unsafe { prefault(&mut v) };
        let t = Instant::now();
        let deadline = t + Duration::from_millis(3);
        sleep_until(deadline, Duration::from_micros(100));
        assert!(Instant::now() >= deadline);
        assert!(current_policy().starts_with("SCHED_"));
        let (lo, hi, w) = mapping_range(v.as_ptr() as usize).expect("heap mapping");
        assert!(w && lo <= v.as_ptr() as usize && hi > lo);
    }
}
