//! Unit tests of the export: the paper's names and shapes, rpb's names and the reasons, both
//! formats round trip bit for bit, bad content refused.

use super::*;
use crate::core::controller::Variant;
use crate::core::controller::{ControllerSpec, M1Kind};
use crate::core::mlp::Activation;
use crate::core::plant::Robots;
use crate::core::rng::Rng;

fn robots(agents: usize) -> BuiltinPlant {
    BuiltinPlant::Robots(Robots::paper(agents))
}

fn controller(spec: &ControllerSpec, agents: usize, seed: u64) -> Controller {
    Controller::random(spec, 4 * agents, 2 * agents, &mut Rng::seed_from_u64(seed))
}

fn names(ts: &[NamedTensor]) -> Vec<String> {
    ts.iter().map(|t| t.name.clone()).collect()
}

fn shapes(ts: &[NamedTensor]) -> BTreeMap<String, Vec<usize>> {
    ts.iter()
        .map(|t| (t.name.clone(), t.shape.clone()))
        .collect()
}

#[test]
fn paper_controller_has_the_paper_state_dict_keys_and_shapes() {
    let c = controller(&ControllerSpec::paper(Variant::Rpb), 2, 1);
    let ts = controller_tensors(&c);
    let want = [
        "c_ren.X",
        "c_ren.Y",
        "c_ren.B2",
        "c_ren.C2",
        "c_ren.D21",
        "c_ren.D22",
        "c_ren.D12",
        "c_ren.init_x",
        "c_ren.eye_mask_H",
        "c_ren.eye_mask_w",
        "MLP.mlp.0.weight",
        "MLP.mlp.0.bias",
        "MLP.mlp.2.weight",
        "MLP.mlp.2.bias",
        "MLP.mlp.4.weight",
        "MLP.mlp.4.bias",
        "MLP.mlp.6.weight",
        "MLP.mlp.6.bias",
    ];
    assert_eq!(names(&ts), want);
    let s = shapes(&ts);
    // n = l = 8, in = 8, out = 4; MLP 12 → 15 → 20 → 14 → 4.
    assert_eq!(s["c_ren.X"], [24, 24]);
    assert_eq!(s["c_ren.Y"], [8, 8]);
    assert_eq!(s["c_ren.B2"], [8, 8]);
    assert_eq!(s["c_ren.C2"], [4, 8]);
    assert_eq!(s["c_ren.D21"], [4, 8]);
    assert_eq!(s["c_ren.D22"], [4, 8]);
    assert_eq!(s["c_ren.D12"], [8, 8]);
    assert_eq!(s["c_ren.init_x"], [1, 1, 8]);
    assert_eq!(s["c_ren.eye_mask_H"], [24, 24]);
    assert_eq!(s["c_ren.eye_mask_w"], [8, 8]);
    assert_eq!(s["MLP.mlp.0.weight"], [15, 12]);
    assert_eq!(s["MLP.mlp.0.bias"], [15]);
    assert_eq!(s["MLP.mlp.2.weight"], [20, 15]);
    assert_eq!(s["MLP.mlp.4.weight"], [14, 20]);
    assert_eq!(s["MLP.mlp.6.weight"], [4, 14]);
    assert_eq!(s["MLP.mlp.6.bias"], [4]);
    // The values are rpb's, in PyTorch's (out, in) layout.
    let mlp = c.mlp.as_ref().unwrap();
    let w0 = &ts[10];
    assert_eq!(w0.data, mlp.layers[0].weight.as_slice());
    assert_eq!(w0.data[12], mlp.layers[0].weight[(1, 0)]);
    let m = metadata(&c, &robots(2));
    assert_eq!(m["naming"], "paper");
    assert_eq!(m["paper_compatible"], "true");
    assert_eq!(m["paper_incompatible"], "");
    assert_eq!(m["amplification"], "20");
    assert_eq!(m["output"], "updated_state");
    assert_eq!(m["mlp_widths"], "12,15,20,14,4");
    assert_eq!(m["h"], "0.05");
    assert_eq!(m["b2"], "0.1");
}

#[test]
fn other_controllers_use_rpb_names_and_say_why() {
    let mut spec = ControllerSpec::paper(Variant::Rpb);
    spec.m1 = M1Kind::Lipschitz;
    spec.gamma = 0.7;
    spec.m1_bound = Some(2.0);
    spec.m2_lipschitz = Some(3.0);
    let c = controller(&spec, 2, 2);
    let ts = controller_tensors(&c);
    let want = [
        "m1.X",
        "m1.Y",
        "m1.X3",
        "m1.Y3",
        "m1.Z3",
        "m1.B2",
        "m1.C2",
        "m1.D21",
        "m1.D12",
        "m1.gamma",
        "m1.bound",
        "m2.lipschitz",
        "m2.0.weight",
        "m2.0.bias",
        "m2.1.weight",
        "m2.1.bias",
        "m2.2.weight",
        "m2.2.bias",
        "m2.3.weight",
        "m2.3.bias",
    ];
    assert_eq!(names(&ts), want);
    let s = shapes(&ts);
    // in = 8, out = 4: d = 4, Z3 is |8 − 4| × 4.
    assert_eq!(s["m1.X3"], [4, 4]);
    assert_eq!(s["m1.Z3"], [4, 4]);
    assert_eq!(s["m1.gamma"], Vec::<usize>::new());
    assert_eq!(ts[9].data, [0.7]);
    let m = metadata(&c, &robots(2));
    assert_eq!(m["naming"], "rpb");
    assert_eq!(m["paper_compatible"], "false");
    assert!(m["paper_incompatible"].contains("Lipschitz (γ-) REN"));
    assert!(m["paper_incompatible"].contains("m1_bound"));
    assert!(m["paper_incompatible"].contains("m2_lipschitz"));
    assert_eq!(m["gamma"], "0.7");
    assert_eq!(m["output"], "current_state");

    // A tanh MLP alone is enough for rpb names; other widths only for incompatibility.
    let mut spec = ControllerSpec::paper(Variant::Rpb);
    spec.mlp_activation = Activation::Tanh;
    let c = controller(&spec, 2, 3);
    assert!(!uses_paper_names(&c));
    assert_eq!(controller_tensors(&c)[0].name, "m1.X");
    let c = controller(&ControllerSpec::paper(Variant::Rpb), 3, 3);
    assert!(uses_paper_names(&c));
    assert!(paper_incompatibilities(&c, &robots(3))[0].contains("widths"));
    // bPB: the paper's names for its REN, but no paper module to load into.
    let c = controller(&ControllerSpec::paper(Variant::Bpb), 2, 4);
    assert_eq!(controller_tensors(&c).len(), 10);
    assert_eq!(metadata(&c, &robots(2))["paper_compatible"], "false");
    // The base controller: only the plant.
    let e = Export::new(&Controller::base(), &robots(2)).unwrap();
    assert_eq!(names(&e.tensors), ["plant.K_p", "plant.K_i"]);
    assert_eq!(e.metadata["m1"], "none");
}

#[test]
fn safetensors_and_json_round_trip_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spec = ControllerSpec::paper(Variant::Rpb);
    spec.m1 = M1Kind::Lipschitz;
    for (k, c) in [
        controller(&ControllerSpec::paper(Variant::Rpb), 2, 5),
        controller(&spec, 3, 6),
    ]
    .into_iter()
    .enumerate()
    {
        let plant = robots(c.ren.as_ref().unwrap().dims().input / 4);
        let e = Export::new(&c, &plant)
            .unwrap()
            .with_meta("experiment", "unit");
        let st = tmp.path().join(format!("c{k}.safetensors"));
        let js = tmp.path().join(format!("c{k}.json"));
        e.write_safetensors(&st).unwrap();
        e.write_json(&js).unwrap();
        for back in [read_safetensors(&st).unwrap(), read_json(&js).unwrap()] {
            assert_eq!(back.metadata, e.metadata);
            assert_eq!(back.tensors.len(), e.tensors.len());
            for t in &e.tensors {
                let b = back.tensor(&t.name).unwrap_or_else(|| panic!("{}", t.name));
                assert_eq!(b.shape, t.shape, "{}", t.name);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&b.data), bits(&t.data), "{}", t.name);
            }
        }
        // The metadata's tensor list keeps the state_dict order the file does not.
        assert_eq!(e.metadata["tensors"], names(&e.tensors).join(","));
    }
    // The raw file is what the format says: 8-byte header length, JSON, F64 data.
    let bytes = std::fs::read(tmp.path().join("c0.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    assert_eq!(header["c_ren.X"]["dtype"], "F64");
    assert_eq!(header["c_ren.X"]["shape"], serde_json::json!([24, 24]));
    assert_eq!(header["__metadata__"]["format"], EXPORT_FORMAT);
    // Both formats are recognised as rpb's, nothing else is.
    assert!(is_export(&bytes));
    assert!(is_export(
        &std::fs::read(tmp.path().join("c0.json")).unwrap()
    ));
    assert!(!is_export(b"{\"format\": \"other\"}"));
    assert!(!is_export(b"hello"));
    assert!(!is_export(&bytes[..20]));
    let back = read_export(&tmp.path().join("c1.json")).unwrap();
    assert_eq!(back.metadata["m1"], "lipschitz");
}

#[test]
fn refuses_duplicates_and_non_finite_json() {
    let tmp = tempfile::tempdir().unwrap();
    let t = NamedTensor::scalar("a", 1.0);
    let err = write_safetensors(&tmp.path().join("d"), &[t.clone(), t], &BTreeMap::new());
    assert!(err.unwrap_err().to_string().contains("twice"));
    let bad = NamedTensor::scalar("a", f64::NAN);
    let err = write_json(&tmp.path().join("n.json"), &[bad], &BTreeMap::new());
    assert!(err.unwrap_err().to_string().contains("non-finite"));
}

/// The controllers of every naming and kind (paper names: rPB; rpb's names: a Lipschitz M1
/// with a bound and a Lipschitz tanh MLP; bPB, paper names) come back from their export bit
/// for bit.
#[test]
fn import_inverts_the_export_for_every_naming() {
    let paper = ControllerSpec::paper(Variant::Rpb);
    let mut own = ControllerSpec::paper(Variant::Rpb);
    own.m1 = M1Kind::Lipschitz;
    own.gamma = 0.5;
    own.m1_bound = Some(2.0);
    own.m2_lipschitz = Some(3.0);
    own.mlp_activation = Activation::Tanh;
    let bpb = ControllerSpec::paper(Variant::Bpb);
    let plant = robots(2);
    for (spec, paper_names) in [(&paper, true), (&own, false), (&bpb, true)] {
        let c = controller(spec, 2, 11);
        assert_eq!(uses_paper_names(&c), paper_names);
        let template = controller(spec, 2, 12);
        assert_ne!(template, c);
        let export = Export::new(&c, &plant).unwrap();
        let back =
            controller_from_tensors(&template, &plant, &export.tensors, Path::new("f")).unwrap();
        assert_eq!(back, c, "{spec:?}");
        // Through both files too.
        let dir = tempfile::tempdir().unwrap();
        for name in ["c.safetensors", "c.json"] {
            let path = dir.path().join(name);
            if name.ends_with(".json") {
                export.write_json(&path).unwrap();
            } else {
                export.write_safetensors(&path).unwrap();
            }
            let tensors = read_state_dict(&path).unwrap();
            let back = controller_from_tensors(&template, &plant, &tensors, &path).unwrap();
            assert_eq!(back, c, "{name}");
        }
    }
}

/// What does not describe the config's controller is refused, saying what: the MLP missing
/// (the authors' best_model.pth), a missing or unexpected key, a shape, a buffer, a setting,
/// a base controller of another plant, a non-finite value; and a torch pickle.
#[test]
fn import_refuses_what_does_not_fit_and_says_what() {
    let plant = robots(2);
    let c = controller(&ControllerSpec::paper(Variant::Rpb), 2, 21);
    let tensors = Export::new(&c, &plant).unwrap().tensors;
    let refusal = |edit: &dyn Fn(&mut Vec<NamedTensor>)| {
        let mut ts = tensors.clone();
        edit(&mut ts);
        controller_from_tensors(&c, &plant, &ts, Path::new("f.safetensors"))
            .unwrap_err()
            .to_string()
    };
    let e = refusal(&|ts| ts.retain(|t| !t.name.starts_with("MLP.")));
    assert!(e.contains("holds M1 (the REN) but not M2 (the MLP"), "{e}");
    let e = refusal(&|ts| ts.retain(|t| t.name != "c_ren.D12"));
    assert!(e.contains("missing keys c_ren.D12;"), "{e}");
    let e = refusal(&|ts| ts.push(NamedTensor::scalar("c_ren.extra", 1.0)));
    assert!(e.contains("unexpected keys c_ren.extra;"), "{e}");
    let e = refusal(&|ts| ts[1] = NamedTensor::new("c_ren.Y", vec![4, 16], ts[1].data.clone()));
    assert!(
        e.contains("c_ren.Y has shape [4, 16], the config's controller [8, 8]"),
        "{e}"
    );
    let e = refusal(&|ts| {
        let t = ts
            .iter_mut()
            .find(|t| t.name == "c_ren.eye_mask_w")
            .unwrap();
        t.data[1] = 1.0;
    });
    assert!(
        e.contains("c_ren.eye_mask_w[1] is 1e0 in the file, 0e0 in the config"),
        "{e}"
    );
    let e = refusal(&|ts| ts.last_mut().unwrap().data[0] += 1e-9);
    assert!(
        e.contains("plant.K_i[0]") && e.contains("another base controller"),
        "{e}"
    );
    let e = refusal(&|ts| ts[0].data[3] = f64::NAN);
    assert!(e.contains("c_ren.X[3] is NaN"), "{e}");
    // Without the plant tensors (the paper's state_dict has none) it is accepted.
    let mut ts = tensors.clone();
    ts.retain(|t| !t.name.starts_with("plant."));
    assert_eq!(
        controller_from_tensors(&c, &plant, &ts, Path::new("f")).unwrap(),
        c
    );
    // A setting stored as a tensor must be the config's.
    let mut spec = ControllerSpec::paper(Variant::Rpb);
    spec.m1_bound = Some(2.0);
    let bounded = controller(&spec, 2, 22);
    let mut ts = Export::new(&bounded, &plant).unwrap().tensors;
    ts.iter_mut().find(|t| t.name == "m1.bound").unwrap().data[0] = 3.0;
    let e = controller_from_tensors(&bounded, &plant, &ts, Path::new("f"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("m1.bound[0] is 3e0 in the file, 2e0 in the config"),
        "{e}"
    );
    // A damaged torch.save archive, and the pickle format before PyTorch 1.6.
    let dir = tempfile::tempdir().unwrap();
    let pth = dir.path().join("best_model.pth");
    std::fs::write(&pth, b"PK\x03\x04 archive/data.pkl").unwrap();
    let e = read_state_dict(&pth).unwrap_err().to_string();
    assert!(e.contains("not a torch.save zip archive"), "{e}");
    std::fs::write(&pth, b"\x80\x02}q\x00.").unwrap();
    let e = read_state_dict(&pth).unwrap_err().to_string();
    assert!(
        e.contains("before PyTorch 1.6") && e.contains("save_file"),
        "{e}"
    );
}

/// A ContractiveREN's state_dict alone (the paper code's `c_ren`, keys without the prefix,
/// as the authors' best_model.pth): refused for rPB (no MLP), read as the REN for bPB.
#[test]
fn a_ren_state_dict_alone_is_the_controllers_ren() {
    let plant = robots(2);
    let bpb = controller(&ControllerSpec::paper(Variant::Bpb), 2, 31);
    let alone: Vec<NamedTensor> = Export::new(&bpb, &plant)
        .unwrap()
        .tensors
        .into_iter()
        .filter_map(|t| {
            let name = t.name.strip_prefix("c_ren.")?.to_string();
            Some(NamedTensor { name, ..t })
        })
        .collect();
    assert_eq!(alone.len(), 10);
    let template = controller(&ControllerSpec::paper(Variant::Bpb), 2, 32);
    assert_eq!(
        controller_from_tensors(&template, &plant, &alone, Path::new("ren.pth")).unwrap(),
        bpb
    );
    let rpb = controller(&ControllerSpec::paper(Variant::Rpb), 2, 33);
    let e = controller_from_tensors(&rpb, &plant, &alone, Path::new("best_model.pth"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("holds M1 (the REN) but not M2 (the MLP"), "{e}");
}

/// A state_dict in float32 (PyTorch's default dtype), written as safetensors.torch would:
/// read with its values widened exactly.
#[test]
fn float32_state_dicts_are_widened_exactly() {
    let values = [0.1f32, -2.5, 3.0e-8, 7.0];
    let bytes: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
    let view =
        ::safetensors::tensor::TensorView::new(::safetensors::Dtype::F32, vec![2, 2], &bytes)
            .unwrap();
    let file = ::safetensors::serialize([("MLP.mlp.0.bias", view)], None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sd.safetensors");
    std::fs::write(&path, file).unwrap();
    let ts = read_state_dict(&path).unwrap();
    assert_eq!(ts.len(), 1);
    assert_eq!(ts[0].shape, [2, 2]);
    let want: Vec<f64> = values.iter().map(|&x| f64::from(x)).collect();
    assert_eq!(ts[0].data, want);
}
