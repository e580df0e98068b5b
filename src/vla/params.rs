//! The policy's parameters by name, for any burn module: read them out (saving, the EMA), put
//! values back (loading, the EMA weights), and clip a step's gradients by their global norm
//! (burn's own clipping is per tensor; the paper clips the global norm).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};
use std::collections::BTreeMap;

/// Parameter values by dotted path: shape and row-major values.
pub type NamedValues = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

#[derive(Default)]
struct Path(Vec<String>);

impl Path {
    fn enter(&mut self, name: &str) {
        self.0.push(name.to_string());
    }
    fn exit(&mut self) {
        self.0.pop();
    }
    fn name(&self) -> String {
        self.0.join(".")
    }
}

struct Reader {
    path: Path,
    out: NamedValues,
}

impl ModuleVisitor for Reader {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.enter(name);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let shape = t.dims().to_vec();
        let values = t.into_data().try_to_vec::<f32>().unwrap_or_default();
        self.out.insert(self.path.name(), (shape, values));
    }
}

/// Every float parameter of `module`, by path.
pub fn read_values<M: Module>(module: &M) -> NamedValues {
    let mut reader = Reader { path: Path::default(), out: NamedValues::new() };
    module.visit(&mut reader);
    reader.out
}

struct Writer<'a> {
    path: Path,
    values: &'a NamedValues,
    problems: Vec<String>,
}

impl ModuleMapper for Writer<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.enter(name);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.exit();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = self.path.name();
        let Some((shape, values)) = self.values.get(&name) else {
            self.problems.push(format!("{name}: missing"));
            return param;
        };
        let values = values.clone();
        let shape = shape.clone();
        let mut problem = None;
        let param = param.map(|t| {
            if t.dims().as_slice() != shape.as_slice() {
                problem = Some(format!("{name}: shape {shape:?}, the network has {:?}", t.dims()));
                return t;
            }
            Tensor::from_data(TensorData::new(values, shape), &t.device())
        });
        self.problems.extend(problem);
        param
    }
}

/// `module` with every float parameter replaced by `values` (same paths and shapes; extra
/// entries are an error too, so a file of another network is refused).
pub fn write_values<M: Module>(module: M, values: &NamedValues) -> Result<M, String> {
    let mut writer = Writer { path: Path::default(), values, problems: Vec::new() };
    let module = module.map(&mut writer);
    let known = read_values(&module);
    writer
        .problems
        .extend(values.keys().filter(|k| !known.contains_key(*k)).map(|k| format!("{k}: not in the network")));
    if writer.problems.is_empty() { Ok(module) } else { Err(writer.problems.join("; ")) }
}

struct GradNorm<'a> {
    grads: &'a GradientsParams,
    sum_sq: f64,
}

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let values = g.into_data().try_to_vec::<f32>().unwrap_or_default();
            self.sum_sq += values.iter().map(|v| f64::from(*v) * f64::from(*v)).sum::<f64>();
        }
    }
}

struct GradScale<'a> {
    grads: &'a mut GradientsParams,
    scale: f32,
}

impl ModuleVisitor for GradScale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g.mul_scalar(self.scale));
        }
    }
}

/// Scale `grads` so their global L2 norm is at most `max_norm`; returns the norm before.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut norm = GradNorm { grads, sum_sq: 0.0 };
    module.visit(&mut norm);
    let total = norm.sum_sq.sqrt();
    if total > max_norm && total.is_finite() {
        module.visit(&mut GradScale { grads, scale: (max_norm / total) as f32 });
    }
    total
}

/// `ema <- decay ema + (1 - decay) current`, entry by entry.
pub fn ema_update(ema: &mut NamedValues, current: &NamedValues, decay: f64) {
    let (d, c) = (decay as f32, (1.0 - decay) as f32);
    for (name, (_, values)) in ema.iter_mut() {
        if let Some((_, now)) = current.get(name) {
            for (e, v) in values.iter_mut().zip(now) {
                *e = d * *e + c * v;
            }
        }
    }
}
