//! The uniform-layout check: a Rust parameter struct that does not mirror the WGSL struct at
//! binding 0 is refused at its first dispatch, with an error naming the shader, the entry
//! point, the Rust type and the difference.

mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::gpu::{Access, ShaderSpec};
use i2uv::ops::pool::{max_pool2d_output, max_pool2d_ref};
use i2uv::{Recorder, Shape};

// `struct Params` of shaders/pool.wgsl, mirrored correctly.
i2uv::uniform_struct! {
    struct PoolParams {
        len: u32,
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        kernel: u32,
        stride: u32,
        pad: u32,
        _pad: [u32; 3],
    }
}

// The last member forgotten: 32 bytes where the shader reads 36.
i2uv::uniform_struct! {
    struct ShortParams {
        len: u32,
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        kernel: u32,
        stride: u32,
    }
}

// Same size and order, one member renamed.
i2uv::uniform_struct! {
    struct RenamedParams {
        len: u32,
        row: u32,
        in_h: u32,
        in_width: u32,
        out_h: u32,
        out_w: u32,
        kernel: u32,
        stride: u32,
        pad: u32,
        _pad: [u32; 3],
    }
}

const WORKGROUP: u32 = 256;

fn spec() -> ShaderSpec {
    ShaderSpec::new(
        "pool.wgsl",
        "max_pool2d",
        &[Access::Read, Access::ReadWrite],
    )
}

fn params(x: Shape, o: Shape) -> PoolParams {
    let len = o.len();
    PoolParams {
        len: len as u32,
        row: i2uv::gpu::grid_1d(len, WORKGROUP)[0] * WORKGROUP,
        in_h: x.h as u32,
        in_w: x.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
        kernel: 3,
        stride: 2,
        pad: 1,
        _pad: [0; 3],
    }
}

#[test]
fn a_matching_struct_dispatches_and_computes() {
    let mut r = rng(11);
    let xs = Shape::new(2, 3, 17, 13);
    let os = max_pool2d_output(xs, 3, 2, 1);
    let x = random(xs, &mut r);
    let out = poisoned(os);
    let groups = i2uv::gpu::grid_1d(os.len(), WORKGROUP);
    let mut rec = Recorder::new(ctx());
    rec.dispatch(&spec(), &params(xs, os), &[&upload(&x), &out], groups)
        .unwrap();
    rec.run().unwrap();
    let got = out.download(ctx()).unwrap();
    let want = HostTensor::from_f64(os, &max_pool2d_ref(xs, &x.to_f64(), 3, 2, 1));
    assert_close("max pool", &got, &want.data, 1e-6);
}

fn refused<P: i2uv::gpu::UniformLayout>(p: &P) -> String {
    let xs = Shape::new(1, 2, 9, 9);
    let os = max_pool2d_output(xs, 3, 2, 1);
    let x = poisoned(xs);
    let out = poisoned(os);
    let groups = i2uv::gpu::grid_1d(os.len(), WORKGROUP);
    let mut rec = Recorder::new(ctx());
    let err = rec
        .dispatch(&spec(), p, &[&x, &out], groups)
        .expect_err("a mismatched uniform struct must be refused")
        .to_string();
    // Nothing was recorded.
    assert_eq!(rec.dispatch_count(), 0);
    for needle in [
        "pool.wgsl",
        "max_pool2d",
        std::any::type_name::<P>(),
        "Params",
    ] {
        assert!(err.contains(needle), "`{needle}` missing from: {err}");
    }
    err
}

#[test]
fn a_struct_of_the_wrong_size_is_refused() {
    let p = params(Shape::new(1, 2, 9, 9), Shape::new(1, 2, 5, 5));
    let short = ShortParams {
        len: p.len,
        row: p.row,
        in_h: p.in_h,
        in_w: p.in_w,
        out_h: p.out_h,
        out_w: p.out_w,
        kernel: p.kernel,
        stride: p.stride,
    };
    let err = refused(&short);
    assert!(
        err.contains("the Rust struct is 32 bytes, the WGSL struct 36 bytes"),
        "{err}"
    );
    assert!(err.contains("WGSL members missing in Rust: `pad`"), "{err}");
}

#[test]
fn a_renamed_member_is_refused() {
    let p = params(Shape::new(1, 2, 9, 9), Shape::new(1, 2, 5, 5));
    let renamed = RenamedParams {
        len: p.len,
        row: p.row,
        in_h: p.in_h,
        in_width: p.in_w,
        out_h: p.out_h,
        out_w: p.out_w,
        kernel: p.kernel,
        stride: p.stride,
        pad: p.pad,
        _pad: [0; 3],
    };
    let err = refused(&renamed);
    assert!(
        err.contains("member 3: `in_width` in Rust, `in_w` in WGSL"),
        "{err}"
    );
    assert!(!err.contains("bytes, the WGSL struct"), "{err}");
}

#[test]
fn the_check_follows_the_entry_point() {
    // The two entry points of augment.wgsl read different structs at binding 0: each is
    // checked against its own.
    let p = params(Shape::new(1, 1, 4, 4), Shape::new(1, 1, 2, 2));
    for (entry, wgsl_type) in [("warp", "WarpParams"), ("positions", "PosParams")] {
        let spec = ShaderSpec::new(
            "augment.wgsl",
            entry,
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        let t: Vec<_> = (0..3).map(|_| poisoned(Shape::new(1, 1, 1, 16))).collect();
        let mut rec = Recorder::new(ctx());
        let err = rec
            .dispatch(&spec, &p, &[&t[0], &t[1], &t[2]], [1, 1, 1])
            .expect_err("the pool parameters are not augment.wgsl's")
            .to_string();
        assert!(
            err.contains(&format!("struct `{wgsl_type}`")) && err.contains(entry),
            "{err}"
        );
    }
}
