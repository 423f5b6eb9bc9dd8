function res = thoraxmesh_eidors_run(in_file, out_file)
% THORAXMESH_EIDORS_RUN  Validate and solve a thoraxmesh-written model with EIDORS.
%
%   res = thoraxmesh_eidors_run(in_file, out_file)
%
% EIDORS must be started (its startup.m run) before the call. in_file is a v7 .mat file
% holding either 'inv_model' or 'fwd_model' and a struct 'task' with fields
%   sigma_h, sigma_i  element conductivities (fine mesh) for two forward solves
%   jacobian          1 to compute the Jacobian at the background (inv_model.jacobian_bkgnd
%                     or, for a fwd_model alone, task.bkgnd)
%   inverse           1 to reconstruct inv_solve(inv_model, vh, vi) (needs inv_model)
%   bkgnd             background conductivity when there is no inv_model
% and res is saved to out_file (v7) with
%   valid, valid_msg     result of valid_inv_model / valid_fwd_model
%   vh, vi               fwd_solve measurements (n_meas x 1)
%   J                    calc_jacobian at the background
%   rec                  inv_solve elem_data
%   t_fwd, t_jac, t_inv  wall-clock seconds of one fwd_solve, calc_jacobian, inv_solve
%                        (EIDORS cache off, so each is computed from scratch)
%   eidors_version, octave_version
%
% Part of thoraxmesh (GPL-3.0-or-later). Written for thoraxmesh; calls EIDORS functions
% but contains no EIDORS code.

  S = load(in_file);
  task = S.task;
  eidors_cache('off');
  eidors_msg('log_level', 0);
  res = struct();
  res.eidors_version = eidors_obj('eidors_version');
  res.octave_version = version();

  if isfield(S, 'inv_model')
    imdl = S.inv_model;
    fmdl = imdl.fwd_model;
    [res.valid, res.valid_msg] = valid_inv_model(imdl);
  else
    imdl = [];
    fmdl = S.fwd_model;
    [res.valid, res.valid_msg] = valid_fwd_model(fmdl);
  end
  res.valid = double(res.valid);

  if isfield(task, 'sigma_h')
    img_h = mk_image(fmdl, task.sigma_h(:));
    img_i = mk_image(fmdl, task.sigma_i(:));
    t0 = tic;
    vh = fwd_solve(img_h);
    res.t_fwd = toc(t0);
    vi = fwd_solve(img_i);
    res.vh = vh.meas;
    res.vi = vi.meas;
  end

  if isfield(task, 'jacobian') && task.jacobian
    if isempty(imdl)
      img_b = mk_image(fmdl, task.bkgnd);
    else
      img_b = calc_jacobian_bkgnd(imdl);
    end
    t0 = tic;
    res.J = calc_jacobian(img_b);
    res.t_jac = toc(t0);
  end

  if isfield(task, 'inverse') && task.inverse && ~isempty(imdl)
    t0 = tic;
    img = inv_solve(imdl, vh, vi);
    res.t_inv = toc(t0);
    res.rec = img.elem_data;
  end

  save('-v7', out_file, 'res');
end
