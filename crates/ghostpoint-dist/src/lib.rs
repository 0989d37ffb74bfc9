//! Data parallelism on PyTorch's own distributed engine: libtorch's c10d `TCPStore` and
//! `ProcessGroupGloo`, bound through `csrc/c10d_shim.cpp`, tensors exchanged with tch.
//!
//! A process learns its place the way a torch worker does, from the variables `torchrun` sets
//! (`RANK`, `LOCAL_RANK`, `WORLD_SIZE`, `MASTER_ADDR`, `MASTER_PORT`; with torchrun's agent store,
//! `TORCHELASTIC_USE_AGENT_STORE` and `TORCHELASTIC_RESTART_COUNT`). Without `WORLD_SIZE` it is a
//! single process and no c10d call is made at all ([`World::single`]).
use std::ffi::{c_char, c_void, CStr, CString};
use std::time::Duration;
use tch::{Kind, Tensor};

#[cfg(not(gp_no_c10d))]
mod ffi {
    use std::ffi::{c_char, c_void};
    /// Opaque `gp_store` / `gp_group` of the shim.
    #[repr(C)]
    pub struct Opaque {
        _p: [u8; 0],
    }
    // Tensors are tch's `C_tensor` pointers, an `at::Tensor*` on the C++ side.
    extern "C" {
        pub fn gp_last_error() -> *const c_char;
        pub fn gp_store_new(
            host: *const c_char,
            port: u16,
            world: i32,
            is_server: bool,
            timeout_ms: i64,
            prefix: *const c_char,
            out: *mut *mut Opaque,
        ) -> i32;
        pub fn gp_store_free(s: *mut Opaque);
        pub fn gp_group_new(
            s: *mut Opaque,
            rank: i32,
            size: i32,
            timeout_ms: i64,
            iface: *const c_char,
            hostname: *const c_char,
            out: *mut *mut Opaque,
        ) -> i32;
        pub fn gp_group_free(g: *mut Opaque);
        pub fn gp_all_reduce_sum(g: *mut Opaque, t: *mut c_void) -> i32;
        pub fn gp_broadcast(g: *mut Opaque, t: *mut c_void, root: i32) -> i32;
        pub fn gp_all_gather(g: *mut Opaque, input: *mut c_void, out: *mut c_void) -> i32;
        pub fn gp_barrier(g: *mut Opaque) -> i32;
        pub fn gp_all_reduce_sum_autograd(g: *mut Opaque, input: *mut c_void, out: *mut *mut c_void) -> i32;
        pub fn gp_reducer_new(g: *mut Opaque, params: *const *mut c_void, n: i64, bucket_numel: i64, out: *mut *mut Opaque) -> i32;
        pub fn gp_reducer_free(r: *mut Opaque);
        pub fn gp_reducer_arm(r: *mut Opaque) -> i32;
        pub fn gp_reducer_finish(r: *mut Opaque, early: *mut i64) -> i32;
    }
}

/// A build without the Gloo headers: every entry point fails with this message.
#[cfg(gp_no_c10d)]
#[allow(clippy::missing_safety_doc)]
mod ffi {
    use std::ffi::{c_char, c_void};
    pub struct Opaque;
    const MSG: &[u8] = b"this build has no data parallelism: the Gloo headers were not found when it was compiled (see crates/ghostpoint-dist/build.rs)\0";
    pub unsafe fn gp_last_error() -> *const c_char {
        MSG.as_ptr() as *const c_char
    }
    pub unsafe fn gp_store_new(_: *const c_char, _: u16, _: i32, _: bool, _: i64, _: *const c_char, _: *mut *mut Opaque) -> i32 {
        1
    }
    pub unsafe fn gp_store_free(_: *mut Opaque) {}
    pub unsafe fn gp_group_new(_: *mut Opaque, _: i32, _: i32, _: i64, _: *const c_char, _: *const c_char, _: *mut *mut Opaque) -> i32 {
        1
    }
    pub unsafe fn gp_group_free(_: *mut Opaque) {}
    pub unsafe fn gp_all_reduce_sum(_: *mut Opaque, _: *mut c_void) -> i32 {
        1
    }
    pub unsafe fn gp_broadcast(_: *mut Opaque, _: *mut c_void, _: i32) -> i32 {
        1
    }
    pub unsafe fn gp_all_gather(_: *mut Opaque, _: *mut c_void, _: *mut c_void) -> i32 {
        1
    }
    pub unsafe fn gp_barrier(_: *mut Opaque) -> i32 {
        1
    }
    pub unsafe fn gp_all_reduce_sum_autograd(_: *mut Opaque, _: *mut c_void, _: *mut *mut c_void) -> i32 {
        1
    }
    pub unsafe fn gp_reducer_new(_: *mut Opaque, _: *const *mut c_void, _: i64, _: i64, _: *mut *mut Opaque) -> i32 {
        1
    }
    pub unsafe fn gp_reducer_free(_: *mut Opaque) {}
    pub unsafe fn gp_reducer_arm(_: *mut Opaque) -> i32 {
        1
    }
    pub unsafe fn gp_reducer_finish(_: *mut Opaque, _: *mut i64) -> i32 {
        1
    }
}

/// A failed collective or set-up, with what was being done.
#[derive(Debug, Clone, PartialEq)]
pub struct DistError(pub String);

impl std::fmt::Display for DistError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DistError {}

pub type Result<T> = std::result::Result<T, DistError>;

/// The shim's return code as a result, its message prefixed with `what`.
fn check(code: i32, what: &str) -> Result<()> {
    if code == 0 {
        return Ok(());
    }
    // SAFETY: the shim returns a pointer to its thread-local, NUL-terminated message.
    let msg = unsafe { CStr::from_ptr(ffi::gp_last_error()) }.to_string_lossy().into_owned();
    Err(DistError(format!("{what}: {}", first_lines(&msg, 4))))
}

/// c10d messages carry a C++ backtrace after their first lines.
fn first_lines(msg: &str, n: usize) -> String {
    msg.lines().take(n).collect::<Vec<_>>().join(" | ")
}

/// Where this process stands, as torchrun (or a hand launch) describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Launch {
    pub rank: usize,
    pub local_rank: usize,
    pub world_size: usize,
    pub master_addr: String,
    pub master_port: u16,
    /// torchrun's agent already hosts the store at MASTER_ADDR:MASTER_PORT: every rank is a client.
    pub agent_store: bool,
    pub restart_count: u64,
    /// `GLOO_SOCKET_IFNAME`: the interface Gloo binds to.
    pub socket_ifname: Option<String>,
}

impl Launch {
    /// From the environment; `None` without `WORLD_SIZE` (a plain single-process run).
    pub fn from_env() -> Result<Option<Launch>> {
        Launch::from_vars(|k| std::env::var(k).ok())
    }

    /// From `var` (the environment, or a table in tests).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Option<Launch>> {
        let Some(world) = var("WORLD_SIZE") else { return Ok(None) };
        let num = |key: &str, text: Option<String>| -> Result<u64> {
            let text = text.ok_or_else(|| DistError(format!("WORLD_SIZE is set but {key} is not (launch with torchrun, or set RANK, WORLD_SIZE, MASTER_ADDR and MASTER_PORT)")))?;
            text.trim().parse().map_err(|_| DistError(format!("{key}={text:?} is not a non-negative integer")))
        };
        let world_size = num("WORLD_SIZE", Some(world))? as usize;
        let rank = num("RANK", var("RANK"))? as usize;
        if world_size == 0 || rank >= world_size {
            return Err(DistError(format!("RANK={rank} must be below WORLD_SIZE={world_size} (and WORLD_SIZE ≥ 1)")));
        }
        let local_rank = match var("LOCAL_RANK") {
            Some(t) => num("LOCAL_RANK", Some(t))? as usize,
            None => rank,
        };
        let master_port = num("MASTER_PORT", var("MASTER_PORT"))?;
        let master_port = u16::try_from(master_port).map_err(|_| DistError(format!("MASTER_PORT={master_port} is not a TCP port")))?;
        let master_addr = var("MASTER_ADDR").ok_or_else(|| DistError("WORLD_SIZE is set but MASTER_ADDR is not".into()))?;
        let agent_store = var("TORCHELASTIC_USE_AGENT_STORE").is_some_and(|v| v.eq_ignore_ascii_case("true"));
        let restart_count = match var("TORCHELASTIC_RESTART_COUNT") {
            Some(t) => num("TORCHELASTIC_RESTART_COUNT", Some(t))?,
            None => 0,
        };
        let socket_ifname = var("GLOO_SOCKET_IFNAME").filter(|s| !s.is_empty());
        Ok(Some(Launch { rank, local_rank, world_size, master_addr, master_port, agent_store, restart_count, socket_ifname }))
    }

    fn loopback(&self) -> bool {
        self.master_addr == "localhost" || self.master_addr.starts_with("127.") || self.master_addr == "::1"
    }
}

struct Group {
    store: *mut ffi::Opaque,
    group: *mut ffi::Opaque,
}

impl Drop for Group {
    fn drop(&mut self) {
        // SAFETY: both were created by the shim and are freed once, the group first (it holds the store).
        unsafe {
            ffi::gp_group_free(self.group);
            ffi::gp_store_free(self.store);
        }
    }
}

/// This process's place among the ranks, and the process group when there are several.
/// Collectives on a single process are the identity (no c10d call).
pub struct World {
    pub rank: usize,
    pub local_rank: usize,
    pub size: usize,
    group: Option<Group>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "World {{ rank: {}, size: {}, c10d: {} }}", self.rank, self.size, self.group.is_some())
    }
}

impl World {
    /// A plain run: rank 0 of 1, no process group.
    pub fn single() -> World {
        World { rank: 0, local_rank: 0, size: 1, group: None }
    }

    /// From the environment ([`Launch::from_env`]): a single process without `WORLD_SIZE`, else the
    /// store and a Gloo group, every collective bounded by `timeout`.
    pub fn from_env(timeout: Duration) -> Result<World> {
        match Launch::from_env()? {
            None => Ok(World::single()),
            Some(l) => World::join(&l, timeout),
        }
    }

    /// Join the ranks of `l` (blocks until all `world_size` have joined, at most `timeout`).
    pub fn join(l: &Launch, timeout: Duration) -> Result<World> {
        let ms = timeout.as_millis().min(i64::MAX as u128) as i64;
        let cstr = |s: &str| CString::new(s).map_err(|_| DistError(format!("{s:?} contains a NUL byte")));
        let host = cstr(&l.master_addr)?;
        let prefix = cstr(&format!("ghostpoint/attempt_{}", l.restart_count))?;
        let is_server = !l.agent_store && l.rank == 0;
        let mut store = std::ptr::null_mut();
        // SAFETY: valid C strings for the call; `store` receives an owned handle on success.
        let code = unsafe { ffi::gp_store_new(host.as_ptr(), l.master_port, l.world_size as i32, is_server, ms, prefix.as_ptr(), &mut store) };
        check(code, &format!("rank {} could not reach the TCPStore at {}:{}", l.rank, l.master_addr, l.master_port))?;
        let iface = l.socket_ifname.as_deref().map(cstr).transpose()?;
        let loopback = cstr("127.0.0.1")?;
        let hostname: *const c_char = if l.loopback() { loopback.as_ptr() } else { std::ptr::null() };
        let mut group = std::ptr::null_mut();
        let iface_ptr = iface.as_ref().map_or(std::ptr::null(), |c| c.as_ptr());
        // SAFETY: `store` is live; the strings outlive the call.
        let code = unsafe { ffi::gp_group_new(store, l.rank as i32, l.world_size as i32, ms, iface_ptr, hostname, &mut group) };
        if let Err(e) = check(code, &format!("rank {} could not join the Gloo process group of {} ranks", l.rank, l.world_size)) {
            // SAFETY: created above, not used again.
            unsafe { ffi::gp_store_free(store) };
            return Err(e);
        }
        Ok(World { rank: l.rank, local_rank: l.local_rank, size: l.world_size, group: Some(Group { store, group }) })
    }

    /// Rank 0 writes checkpoints, metrics and progress.
    pub fn is_main(&self) -> bool {
        self.rank == 0
    }

    /// Whether collectives go through c10d (a launched run, even of one rank).
    pub fn distributed(&self) -> bool {
        self.group.is_some()
    }

    /// In place, the sum over ranks. `t` must be a contiguous CPU tensor (Gloo).
    pub fn all_reduce_sum(&self, t: &mut Tensor) -> Result<()> {
        let Some(g) = &self.group else { return Ok(()) };
        contiguous_cpu(t, "all_reduce")?;
        // SAFETY: `t` is a live tensor handle; the shim reads and writes it in place.
        check(unsafe { ffi::gp_all_reduce_sum(g.group, t.as_mut_ptr() as *mut c_void) }, "all_reduce")
    }

    /// In place, rank `root`'s values on every rank.
    pub fn broadcast(&self, t: &mut Tensor, root: usize) -> Result<()> {
        let Some(g) = &self.group else { return Ok(()) };
        contiguous_cpu(t, "broadcast")?;
        // SAFETY: as for all_reduce.
        check(unsafe { ffi::gp_broadcast(g.group, t.as_mut_ptr() as *mut c_void, root as i32) }, "broadcast")
    }

    /// Every rank's `t` stacked in rank order: `[size, ..t.shape]`.
    pub fn all_gather(&self, t: &Tensor) -> Result<Tensor> {
        let Some(g) = &self.group else { return Ok(t.unsqueeze(0)) };
        let mut input = t.contiguous();
        contiguous_cpu(&input, "all_gather")?;
        let mut shape = vec![self.size as i64];
        shape.extend(t.size());
        let mut out = Tensor::zeros(shape.as_slice(), (t.kind(), t.device()));
        // SAFETY: both handles are live; `out` has `size` rows of `t`'s shape, as the shim checks.
        let code = unsafe { ffi::gp_all_gather(g.group, input.as_mut_ptr() as *mut c_void, out.as_mut_ptr() as *mut c_void) };
        check(code, "all_gather")?;
        Ok(out)
    }

    /// The sum over ranks of `t` as a new tensor that autograd differentiates: the gradient reaching
    /// each rank's `t` is the sum over ranks of the gradients of the result (torch.distributed.nn's
    /// `all_reduce`). Every rank must run the backward through it, in the same order. On a single
    /// process, `t` itself.
    pub fn all_reduce_sum_autograd(&self, t: &Tensor) -> Result<Tensor> {
        let Some(g) = &self.group else { return Ok(t.shallow_clone()) };
        contiguous_cpu(t, "all_reduce (autograd)")?;
        let mut input = t.shallow_clone();
        let mut out: *mut c_void = std::ptr::null_mut();
        // SAFETY: `input` is a live handle; on success the shim returns a new `at::Tensor*` that
        // the returned Tensor owns (and frees), as tch's own constructors do.
        let code = unsafe { ffi::gp_all_reduce_sum_autograd(g.group, input.as_mut_ptr() as *mut c_void, &mut out) };
        check(code, "all_reduce (autograd)")?;
        Ok(unsafe { Tensor::from_ptr(out as *mut torch_sys::C_tensor) })
    }

    /// A gradient reducer over `params` (trainable leaf tensors, in the same order on every rank)
    /// that averages their gradients over the ranks while the backward runs ([`Reducer`]); `None` on
    /// a single process.
    pub fn reducer(&self, params: &[Tensor], bucket_numel: i64) -> Result<Option<Reducer<'_>>> {
        let Some(g) = &self.group else { return Ok(None) };
        let mut handles: Vec<Tensor> = params.iter().map(|p| p.shallow_clone()).collect();
        let ptrs: Vec<*mut c_void> = handles.iter_mut().map(|t| t.as_mut_ptr() as *mut c_void).collect();
        let mut out = std::ptr::null_mut();
        // SAFETY: the handles are live for the call; the shim copies the tensors (sharing storage and
        // autograd metadata) and returns an owned reducer.
        let code = unsafe { ffi::gp_reducer_new(g.group, ptrs.as_ptr(), ptrs.len() as i64, bucket_numel, &mut out) };
        check(code, "gradient reducer")?;
        Ok(Some(Reducer { ptr: out, _world: std::marker::PhantomData }))
    }

    /// Every rank waits until all have arrived.
    pub fn barrier(&self) -> Result<()> {
        let Some(g) = &self.group else { return Ok(()) };
        // SAFETY: the group is live.
        check(unsafe { ffi::gp_barrier(g.group) }, "barrier")
    }

    /// Sum over ranks of an f64 (a scalar on every rank).
    pub fn sum_f64(&self, x: f64) -> Result<f64> {
        let mut t = Tensor::from_slice(&[x]).to_kind(Kind::Double);
        self.all_reduce_sum(&mut t)?;
        Ok(t.double_value(&[0]))
    }
}

/// DDP's overlap of the gradient all-reduce with the backward, in the shim (`gp_reducer`): a hook
/// after each parameter's gradient accumulation; a bucket whose parameters are all ready starts its
/// all-reduce at once, buckets always in the same order on every rank. Call [`Reducer::arm`] before the
/// backward that ends an optimizer step's accumulation and [`Reducer::finish`] after it: the
/// parameters' gradients are then the averages over the ranks. A parameter without a gradient on this
/// rank takes part as zeros; one that no rank has a gradient for keeps none. Dropping the reducer
/// removes its hooks.
pub struct Reducer<'w> {
    ptr: *mut ffi::Opaque,
    _world: std::marker::PhantomData<&'w World>,
}

impl Reducer<'_> {
    /// The next backward is the step's last: reduce as the gradients become ready.
    pub fn arm(&mut self) -> Result<()> {
        // SAFETY: the reducer is live (owned by self).
        check(unsafe { ffi::gp_reducer_arm(self.ptr) }, "gradient reducer (arm)")
    }

    /// Every bucket reduced and written back; returns how many buckets started during the backward.
    pub fn finish(&mut self) -> Result<usize> {
        let mut early = 0i64;
        // SAFETY: as for arm.
        check(unsafe { ffi::gp_reducer_finish(self.ptr, &mut early) }, "gradient reducer (finish)")?;
        Ok(early as usize)
    }
}

impl Drop for Reducer<'_> {
    fn drop(&mut self) {
        // SAFETY: created by the shim, freed once; its group outlives it (the borrow of World).
        unsafe { ffi::gp_reducer_free(self.ptr) }
    }
}

fn contiguous_cpu(t: &Tensor, what: &str) -> Result<()> {
    if t.device() != tch::Device::Cpu || !t.is_contiguous() {
        return Err(DistError(format!("{what}: the tensor must be contiguous on the CPU for Gloo (got {:?}, contiguous {})", t.device(), t.is_contiguous())));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn vars(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn launch_from_torchrun_variables() {
        assert_eq!(Launch::from_vars(vars(&[])).unwrap(), None);
        let l = Launch::from_vars(vars(&[
            ("WORLD_SIZE", "4"),
            ("RANK", "3"),
            ("LOCAL_RANK", "1"),
            ("MASTER_ADDR", "10.0.0.2"),
            ("MASTER_PORT", "29500"),
            ("TORCHELASTIC_USE_AGENT_STORE", "True"),
            ("TORCHELASTIC_RESTART_COUNT", "2"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!((l.rank, l.local_rank, l.world_size, l.master_port, l.agent_store, l.restart_count), (3, 1, 4, 29500, true, 2));
        assert!(!l.loopback());
    }

    #[test]
    fn bad_launch_variables_are_named() {
        let e = Launch::from_vars(vars(&[("WORLD_SIZE", "2"), ("MASTER_ADDR", "a"), ("MASTER_PORT", "1")])).unwrap_err();
        assert!(e.0.contains("RANK is not"), "{e}");
        let e = Launch::from_vars(vars(&[("WORLD_SIZE", "2"), ("RANK", "2"), ("MASTER_ADDR", "a"), ("MASTER_PORT", "1")])).unwrap_err();
        assert!(e.0.contains("RANK=2 must be below WORLD_SIZE=2"), "{e}");
        let e = Launch::from_vars(vars(&[("WORLD_SIZE", "x")])).unwrap_err();
        assert!(e.0.contains("WORLD_SIZE=\"x\""), "{e}");
        let e = Launch::from_vars(vars(&[("WORLD_SIZE", "1"), ("RANK", "0"), ("MASTER_ADDR", "a"), ("MASTER_PORT", "70000")])).unwrap_err();
        assert!(e.0.contains("not a TCP port"), "{e}");
    }

    #[test]
    fn a_single_world_is_the_identity() {
        let w = World::single();
        let mut t = Tensor::from_slice(&[1.0f32, 2.0]);
        w.all_reduce_sum(&mut t).unwrap();
        w.broadcast(&mut t, 0).unwrap();
        assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![1.0, 2.0]);
        assert_eq!(w.all_gather(&t).unwrap().size(), vec![1, 2]);
        assert!(w.is_main() && !w.distributed());
    }
}
